"""After the last cycle: how the run ended, in words, and what is done with the vehicle.

Whatever ended the cycles (the duration, a stop, a lost link, a battery land, a takeover), the
loop comes here once (loop.py `CompanionLoop._run`'s finally): the goal builder and the torque
thread are stopped, the battery's end reading is taken, and the vehicle is landed and disarmed
(link.land_and_disarm) unless the pilot has it: a vehicle someone else took is never landed.
"""
from __future__ import annotations

STOPPED = "stopped"
RETURNING = "duration (on the way back to the start: low battery)"


def stop_reason(stopped_by: str, stop_asked: bool, going_home: bool) -> str:
    """stopped_by once the cycles are over: a stop() (Ctrl-C) that ended a run still "duration"
    says so; a run whose duration ended on its way back for a low battery says that."""
    if stop_asked and stopped_by == "duration":
        return STOPPED
    if going_home and stopped_by == "duration":
        return RETURNING
    return stopped_by


def finish(loop, res, att_thread) -> None:
    """The run's end, in order: nothing more is planned or built, the torque thread is joined,
    the battery's last reading is kept, then the vehicle is landed and disarmed where the run
    asks for it and nobody else holds it."""
    loop.stop()
    loop.goals.close()
    res.references_failed = loop.goals.references_failed
    if att_thread is not None:
        att_thread.join(timeout=1.0)
        if res.realtime is not None:   # how late the states the torque acted on were
            res.realtime["torque_state_age_ms"] = loop.output.age_summary()
    res.yielded = loop.left_yielded()
    loop.battery.add(loop.link.refresh_battery(), loop.t_last)   # the run's end reading
    res.battery = loop.battery.summary()
    if res.battery is not None:
        res.battery.update(loop.levels.summary())
    if loop.land_at_end and not res.yielded:   # never land a vehicle the pilot holds
        res.stop_report = loop.link.land_and_disarm()
