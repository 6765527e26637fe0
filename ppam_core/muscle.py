"""PPAM force and volume characteristics (§2.2.1, eqs 2.2-2.3): polynomial fits in contraction %."""

from ppam_core.jit import kernel

# Force fit (2.2): F = p * l0^2 * f(eps), p in bar, l0 in m, eps in %.
F0, F1, F2, F3, F4 = 146099.0, 128611.6, -7178.93, 171.623, -2.0413
# Volume fit (2.3): V = l0^3 * v(eps) in ml with l0 in m.
V0, V1, V2, V3, V4, V5 = 71728.0, 30080.0, -2386.3, 113.82, -2.6296, 0.02254

USABLE_CONTRACTION_PCT = (5.0, 35.0)  # outside this the fits extrapolate


@kernel(inline="always")
def force_function(eps_pct: float) -> float:
    """f(eps) of (2.2), N/(bar m^2)."""
    e = eps_pct
    return ((F4 * e + F3) * e + F2) * e + F1 + F0 / e


@kernel(inline="always")
def force_function_slope(eps_pct: float) -> float:
    """df/deps, per %."""
    e = eps_pct
    return (3.0 * F4 * e + 2.0 * F3) * e + F2 - F0 / (e * e)


# The volume and its slope are on the plant's critical path (contraction -> volume -> dp/dt, at
# every RK4 stage): they are evaluated in Estrin's form, pairs of terms combined by powers of
# eps^2, a chain half as deep as Horner's (a 6 s simulation ~3 % faster).
@kernel(inline="always")
def volume_function(eps_pct: float) -> float:
    """v(eps) of (2.3), ml/m^3."""
    e = eps_pct
    e2 = e * e
    return (V0 + V1 * e) + e2 * ((V2 + V3 * e) + e2 * (V4 + V5 * e))


@kernel(inline="always")
def volume_function_slope(eps_pct: float) -> float:
    e = eps_pct
    e2 = e * e
    return (V1 + 2.0 * V2 * e) + e2 * ((3.0 * V3 + 4.0 * V4 * e) + e2 * (5.0 * V5))
