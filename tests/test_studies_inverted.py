"""`ppam study inverted`: the thesis's p_s investigation on the inverted pendulum (L1574)."""

from __future__ import annotations

from ppam_core.config import load_config
from ppam_core.studies.inverted import run_inverted


def test_the_inverted_pendulum_needs_more_ps_and_the_servo_to_stay_up():
    result = run_inverted(load_config(), frequencies_hz=[1.75], ps_range_nm=(20.0, 40.0, 20.0),
                          gains=((400.0, 40.0), (0.0, 0.0)))
    (f,) = result.frequencies
    # gravity now adds to the stiffness the trajectory asks for: K-tilde = D omega^2 + |M_g| cos theta
    assert f.ps_calculated_nm > f.ps_calculated_upright_nm + 5.0
    default, open_loop = result.gains
    assert default.held_ps_nm == [20.0, 40.0]
    assert open_loop.held_ps_nm == [] and open_loop.worst_max_error_deg > 2.0
    assert all(p.closed_frequency_hz > 0.0 for p in f.points)
