"""Identification procedures: runs that give `ppam identify` well-conditioned data."""

from __future__ import annotations

# Recordings that give `ppam identify` well-conditioned data: each a run with these
# settings under the configuration (--config and --set still apply on top).
PROCEDURES: dict[str, tuple[dict, str]] = {
    "tracking": ({"run": {"duration_s": 10.0}},
                 "the configured trajectory: m1, friction, n and the valves together"),
    "closed-oscillation": ({"trajectory": {"amplitude_deg": 10.0, "release_s": 2.0, "release_valves": "closed"},
                            "run": {"duration_s": 5.0}, "energy": {"start_s": 1.0}},
                           "2 s of tracking, then every valve closed: the muscles' polytropic stiffness (n, dead volume)"),
    "vented-oscillation": ({"trajectory": {"amplitude_deg": 10.0, "frequency_hz": 0.8, "release_s": 1.0,
                                           "release_valves": "vented"},
                            "run": {"duration_s": 6.0}, "energy": {"start_s": 0.5}},
                           "1 s of tracking, then the muscles vented: inertia and friction alone (sealed muscles "
                           "stiffen the joint, so only vented ones show D)"),
}
