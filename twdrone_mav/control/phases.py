"""The run as a state machine: which phase it is in, and what each cycle does there (pure).

    ARMING --engaged--> ENGAGED --takeover--> YIELDED --handed back--> RESUMING --ready--> ENGAGED
       |                   |                     |                        |--failed--> YIELDED
       +-------------------+---------------------+------------------------+--end--> ENDING -> ENDED

- ARMING: preflight, refusals, parameters, the mode switch and the arm (control/arming.py);
- ENGAGED: the vehicle is the companion's (its mode, armed): it drives and flies;
- YIELDED: someone else took the vehicle (docs/design.md 1: the autopilot and its pilot always
  win); with link.on_takeover = "wait" the companion streams a standby setpoint until the
  pilot hands it back, with "exit" the run ends at once, sending nothing more;
- RESUMING: handed back; the reference from where the vehicle is to the goal is being built;
- ENDING: the cycles are over; the vehicle is landed and disarmed unless the pilot has it
  (control/ending.py); ENDED: the result is final.

`RunPhase` holds the phase and what the rules compare against (the HEARTBEAT count when the
vehicle became the companion's, or when it was taken); the loop keeps one and replaces it through
the transition functions below, each tested beside this module (tests/test_control_phases.py).
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import Callable


class Phase(enum.Enum):
    ARMING = "arming"
    ENGAGED = "engaged"
    YIELDED = "yielded"
    RESUMING = "resuming"
    ENDING = "ending"
    ENDED = "ended"


class Action(enum.Enum):
    """What one cycle does (`cycle_action`)."""
    STANDBY = "standby"     # yielded or resuming: the pilot has the vehicle
    TAKEOVER = "takeover"   # the vehicle was just taken: yield this cycle
    BREACH = "breach"       # outside the fence: act on it (once)
    SAFE = "safe"           # telemetry unfit to plan on: the safe action
    PLAN = "plan"           # plan and send
    REST = "rest"           # set down and arrived: no thrust, level, until it is still


@dataclass(frozen=True)
class RunPhase:
    phase: Phase = Phase.ARMING
    engaged_heartbeats: int | None = None   # HEARTBEAT count when the vehicle became ours
    yielded_heartbeats: int | None = None   # HEARTBEAT count at the takeover, while yielded
    breached: bool = False                  # a fence breach was acted on (it is acted on once)
    resting: bool = False                   # ending, arrived at the spot: at rest until still

    @property
    def yielded(self) -> bool:
        """The pilot has the vehicle (yielded, or handed back but not yet planned on)."""
        return self.phase in (Phase.YIELDED, Phase.RESUMING)


def engaged(state: RunPhase, heartbeats: int) -> RunPhase:
    """Armed in the companion's mode: from here a newer HEARTBEAT that says otherwise is a
    takeover (decisions.takeover)."""
    return replace(state, phase=Phase.ENGAGED, engaged_heartbeats=heartbeats,
                   yielded_heartbeats=None)


def taken_over(state: RunPhase, heartbeats: int, on_takeover: str) -> RunPhase:
    """Someone else took the vehicle. link.on_takeover = "exit": the run ends (ENDING, yielded
    for good); "wait": YIELDED until handed back."""
    phase = Phase.ENDING if on_takeover == "exit" else Phase.YIELDED
    return replace(state, phase=phase, yielded_heartbeats=heartbeats)


def handed_back(state: RunPhase) -> RunPhase:
    """A HEARTBEAT says the companion's mode again, armed: build the way to the goal."""
    assert state.phase is Phase.YIELDED, state
    return replace(state, phase=Phase.RESUMING)


def resume_failed(state: RunPhase) -> RunPhase:
    """The way to the goal could not be built: it stays yielded (and says so)."""
    return replace(state, phase=Phase.YIELDED)


def resumed(state: RunPhase, heartbeats: int) -> RunPhase:
    """The reference is ready: the companion flies again, engaged from this HEARTBEAT on."""
    assert state.phase is Phase.RESUMING, state
    return engaged(state, heartbeats)


def breach_acted_on(state: RunPhase) -> RunPhase:
    return replace(state, breached=True)


def ending(state: RunPhase) -> RunPhase:
    """The cycles are over (duration, stop, a lost link, a battery land, a takeover "exit")."""
    return replace(state, phase=Phase.ENDING) if state.phase is not Phase.ENDED else state


def at_rest(state: RunPhase) -> RunPhase:
    """Set down at its spot: nothing more is planned; the vehicle rests until it is still."""
    assert state.phase is Phase.ENDING, state
    return replace(state, resting=True)


def ended(state: RunPhase) -> RunPhase:
    return replace(state, phase=Phase.ENDED)


def left_yielded(state: RunPhase) -> bool:
    """Whether the run ends with the vehicle in someone else's hands (never land it then)."""
    return state.yielded_heartbeats is not None


def cycle_action(state: RunPhase, takeover: Callable[[], str | None], problem: str | None,
                 breach: Callable[[], str | None]) -> tuple[Action, str | None]:
    """(what this cycle does, why). takeover() -> why the vehicle is no longer the companion's
    (decisions.takeover); problem: why the telemetry cannot be planned on (decisions.
    safety_problem); breach() -> why the vehicle is outside the fence (decisions.fence_breach).
    The pilot first, then the fence (on good telemetry only, acted on once, and not while the
    run is ending: the vehicle is being set down), then the telemetry."""
    if state.yielded:
        return Action.STANDBY, None
    if why := takeover():
        return Action.TAKEOVER, why
    if not (problem or state.breached or state.phase is Phase.ENDING) and (why := breach()):
        return Action.BREACH, why
    if problem:
        return Action.SAFE, problem
    if state.resting:
        return Action.REST, None
    return Action.PLAN, None
