"""The bring-up check's steps as the operator sees them: their order, their prompts, which need a
confirmation, and the shape of a check. Pure data (the dashboard imports it without the control
loop); the steps themselves run in server/control/rig_check.py.
"""

from __future__ import annotations

from dataclasses import dataclass

from ppam_core.signals import SIGNAL_NAMES

SWING_DEG = 20.0
SWING_RECORD_S = 6.0
FILL_BAR_ABS = 2.0  # an exhaust is checked from here (both muscles filled)


@dataclass(frozen=True)
class Step:
    kind: str  # channels | swing | valve
    signal: str | None = None
    prompt: str = ""

    @property
    def key(self) -> str:
        return self.kind if self.signal is None else f"{self.kind}:{self.signal}"

    @property
    def needs_confirmation(self) -> bool:
        return self.kind != "channels"


def _valve_prompt(signal: str) -> str:
    muscle, kind, letter = signal[1], *signal[3:].split("_")
    action = (f"fills muscle {muscle} briefly" if kind == "inlet"
              else f"fills both muscles to {FILL_BAR_ABS:g} bar abs, then lets muscle {muscle} out briefly")
    return (f"Pulse {signal} (muscle {muscle}, {kind} valve {letter.upper()}): the rig {action}. "
            "Supply on, hands clear of the pendulum.")


def steps(swing_deg: float = SWING_DEG, record_s: float = SWING_RECORD_S) -> list[Step]:
    swing = Step("swing", None, f"Within {record_s:g} s of confirming, move the pendulum by hand to the "
                                f"+{swing_deg:g} deg mark (towards muscle 1), hold it there a moment, and bring it "
                                "back to rest.")
    return [Step("channels", None, "Reads every channel with every exhaust open (pendulum hanging free at rest)."),
            swing, *(Step("valve", s, _valve_prompt(s)) for s in SIGNAL_NAMES)]


def check(name: str, passed: bool, detail: str) -> dict:
    return {"name": name, "pass": bool(passed), "detail": detail}


def summary(checks: list[dict]) -> dict:
    return {"pass": bool(checks) and all(c["pass"] for c in checks), "checks": checks}
