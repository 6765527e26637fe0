"""Names vulture (`vulture ppam_core hardware server vulture_whitelist.py --min-confidence 60`,
tests/test_dead_code.py) reports as unused that are used: by a framework that reads them by
name, by a serialiser, through a library's attribute setter, by a string, or by the tests only.
Vulture only reads this file (each name here counts as a use); nothing imports it."""


class _Any:
    """Any attribute of it is itself: what vulture's whitelists write `_.name` with."""

    def __getattr__(self, name: str) -> "_Any":
        return self


_ = _Any()

_ = (
    # pydantic reads these by name
    _.model_config,  # every model's configuration (extra="forbid", frozen, ...)
    _._count_edges_terminals,  # @model_validator of EncoderMap
    _._complete,  # @model_validator of ChannelMap
    _._within_joint_range,  # @model_validator of TrajectoryConfig
    _._table_name,  # @field_validator("table") of BangBangConfig
    _._ps_clamp_ordered,  # @model_validator of ControllerConfig
    _._cross_checks,  # @model_validator of ExperimentConfig
    _._shape,  # @model_validator of SeriesPlan
    # response models' fields: FastAPI serialises and documents them (OpenAPI)
    _.stopping,  # RunStopping: POST /api/runs/{id}/stop
    _.applied_to_run,  # GainsResult: POST /api/gains
    _.nominal_c_std_l_min_bar,  # ValveConductance
    _.stderr_std_l_min_bar,  # ValveConductance
    _.ratio_stderr,  # ValveConductance
    _.pressure_slope_bar_s,  # ValveTestResult, LeakTestResult
    _.conductance,  # ValveTestResult
    _.controller_pid,  # Health: GET /api/health
    _.matrix,  # CorrelationView (identification)
    _.residual_rms,  # IdentificationView
    _.drawn_negative,  # ChannelInfo: GET /api/channels (server.runs.channels' dataclass, sent with asdict)
    _.energy_columns,  # Comparison: GET /api/runs/{id}/compare/{other_id}
    _.run_summary,  # SimulationComparison: GET /api/runs/{id}/compare-simulation
    _.simulation_summary,  # SimulationComparison
    _.overlay,  # SimulationComparison
    # FastAPI route handlers and hooks, registered by their decorators
    _.get_config,  # GET /api/config
    _.config_schema,  # GET /api/config/schema
    _.put_config,  # PUT /api/config
    _.patch_config,  # PATCH /api/config
    _.get_lease,  # GET /api/lease
    _.use_as_model,  # POST /api/identify/apply
    _.login_form,  # GET /login
    _.login,  # POST /login
    _.docs,  # GET /docs
    _.dashboard_socket,  # websocket /
    _.data_csv,  # GET /api/runs/{id}/data.csv
    _.data_mat,  # GET /api/runs/{id}/data.mat
    _.report_pdf_route,  # GET /api/runs/{id}/report.pdf
    _.report_json_route,  # GET /api/runs/{id}/report.json
    _.result_json,  # GET /api/series/{id}/result.json
    _.result_csv_route,  # GET /api/series/{id}/result.csv
    _.result_png_route,  # GET /api/series/{id}/result.png
    _.workspace_page,  # GET /workspace
    _.workspace_asset,  # GET /workspace/assets/{name}
    _.live_window,  # GET /api/telemetry/window
    _.run_review,  # GET /api/runs/{id}/review
    _.run_events,  # GET /api/runs/{id}/events
    _.compare_simulation,  # GET /api/runs/{id}/compare-simulation
    _.compare_two,  # GET /api/runs/{id}/compare/{other_id}
    _.data_mcap,  # GET /api/runs/{id}/data.mcap
    _._request_invalid,  # @app.exception_handler(RequestValidationError)
    _._http,  # @app.exception_handler(StarletteHTTPException)
    _._invalid,  # @app.exception_handler(Invalid)
    _.openapi,  # app.openapi: FastAPI calls it for /openapi.json
    # dataclass fields written out with dataclasses.asdict
    _.rms_residual_bar,  # ChannelFit.as_dict: the calibration file
    _.closed_frequency_hz,  # InvertedResult.to_json
    _.air_in_mg,  # SweepResult.to_json
    _.air_out_mg,  # SweepResult.to_json
    _.valve_in_ms,  # SweepResult.to_json
    _.bottom,  # Margins: fig.subplots_adjust(**asdict(margins))
    _.hspace,  # Margins: fig.subplots_adjust(**asdict(margins))
    # a library's properties, set to configure it
    _.do_tristate,  # nidaqmx digital output channel
    _.verify_array_shape,  # nidaqmx stream writer
    _.animated,  # viser progress bar
    _.position,  # viser initial camera
    _.look_at,  # viser initial camera
    _.up,  # viser initial camera
    _.wxyz,  # viser scene node
    _.colors,  # viser line segments
    # called by name
    _.create_run,  # the rig process's store writer: writer.call("create_run", ...)
    _.set_status,  # writer.call / submit by name
    _.end_run,  # writer.call / submit by name
    _.abort_unfinished,  # writer.call by name
    _.append_chunk,  # writer.submit by name
    _.create_series,  # writer.call by name
    _.set_series,  # writer.call by name
    _.add_series_run,  # writer.call by name
    _.stop_unfinished_series,  # writer.call by name
    _.rig_process_main,  # rig_client.RIG_PROCESS_MAIN, "module:function", spawned by name
    _.__qualname__,  # RigClient's derived command methods: their name in tracebacks and help()
    # the state vector's layout, named in full (the accumulators are addressed as AIR_IN1 + j)
    _.AIR_IN2,
    _.AIR_EX1,
    _.AIR_EX2,
    _.EXERGY_IN1,
    _.EXERGY_IN2,
    # read by the tests (observable state they assert on, or a reference they compare with)
    _.missed_samples,  # NidaqRig: the card's late samples (tests/test_rig_nidaq.py, test_nidaq_device.py)
    _.suppressed,  # RateLimitedLog's dropped lines (tests/test_web_bounds.py)
    _._effective,  # SimRig: the signals the plant was issued (tests/test_rig_check.py)
    _.worst_ps,  # ModelChange (tests/test_parameters_study.py)
    _.worker_pids,  # the study pool's workers (tests/test_executors.py kills one)
    _.output,  # Controller.output(): one step's outputs, compared with the loop's records (tests/test_controller.py)
    _.theta_des_rad,  # ControllerOutput, read through Controller.output()
    _.omega_des_rad_s,  # ControllerOutput
    _.p1_des_bar,  # ControllerOutput
    _.p2_des_bar,  # ControllerOutput
    _.torque_des_nm,  # ControllerOutput
    _.omega_used_rad_s,  # ControllerOutput
    _.plant_rhs,  # the plant's ODE as one kernel: tests/test_invariants.py integrates it with scipy's DOP853
    _.mat_bytes,  # a document's whole MAT file: the tests' reference for the streamed data.mat
    _.WINDOW_OPERATIONS,  # the window reads whose t0/t1 order JSON Schema cannot state (tests/test_schema_fuzz.py)
    _.message_event,  # viser's message buffer reads it (server/web/viser_wakeup.py replaces it)
)
