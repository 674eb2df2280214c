"""What a Controller reports on `diagnostics` (controller/ros/node.py publishes it): built on
demand, off the step's hot path. `c` is the controller.core.controller.Controller (not
imported: it imports this module)."""

from __future__ import annotations

from typing import Any

from controller.perception.readings import battery_note


def controller_diagnostics(c: Any, now: float) -> dict[str, Any]:
    ages = {name: (None if t.latest is None else round(t.age(now), 4)) for name, t in c._tracks.items()}
    refused = {name: t.refused for name, t in c._tracks.items() if t.refused}
    reason = c._last.reason if c._last is not None else "not started"
    battery = c._tracks["battery"].latest
    t, d = c._transition, c._docking
    return {"mode": c.mode_state.mode.value, "reason": reason, "fault": c._fault or "",
            "sensor_ages": ages, "refused": refused, "learning": c.learning, "vetoes": c.vetoes,
            "collisions": c.collisions, "model_id": c.policy.model_id, "provider": c.policy.provider,
            "steps": c.steps, "battery": c._battery(now),
            "battery_note": (battery_note(battery) or "") if battery is not None else "",
            "transition": {} if t is None else {"source": t.source.value, "target": t.target.value,
                                                "reason": t.reason, "battery": t.battery, "time": t.time},
            "docking": {} if d is None else {"phase": d.phase.value, "attempt": d.attempt,
                                             "failures": "; ".join(d.failures)},
            **c.place.diagnostics(), **({} if c.place_feed is None else c.place_feed.diagnostics())}
