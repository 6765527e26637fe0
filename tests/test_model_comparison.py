"""The payoff of identification: on a rig whose model differs from the nominal, the
calculated p_s (3.13) of the rig's own model lands on the rig's sweep optimum, the nominal's does
not, and the rig's model in the controller saves air and tracks better."""

from __future__ import annotations

from truth_records import TRUTH

from ppam_core.config import load_config
from ppam_core.identification.menu import with_values
from ppam_core.studies.model_comparison import compare_models


def test_the_rigs_own_model_calculates_its_sweep_optimum_and_the_nominal_model_misses_it():
    base = load_config()
    truth = with_values(base, TRUTH)
    c = compare_models(base, {"nominal": base, "truth": truth}, truth, [float(p) for p in range(33, 45)])
    nominal, own = c.rows
    assert abs(nominal.ps_calculated_nm - 34.9) < 0.1  # SPEC §8 at 2 Hz with the defaults
    assert abs(own.ps_calculated_nm - c.truth_sweep_optimum_nm) <= 1.5
    assert abs(nominal.ps_calculated_nm - c.truth_sweep_optimum_nm) > 1.5
    assert own.exergy_in_j < nominal.exergy_in_j and own.rms_error_deg < nominal.rms_error_deg
