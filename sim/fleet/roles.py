"""Which process commands which vehicle: the one fact that the plant, the launcher and
`flotilla top` all need about a fleet's controllers, by the names of their tokens."""

from __future__ import annotations

from net import keys
from sim.scenario import Scenario


def commanders(scn: Scenario) -> dict[int, str]:
    """Who sends vehicle i's commands, by its name in the membership: agent i (the MPC,
    or the distributed NSB variant, `controller.estimate = "neighbours"`), or the one
    NSB process for every vehicle (`controller.kind = "nsb"`, the central estimate)."""
    if scn.control.nsb_process:
        return dict.fromkeys(range(scn.vehicles), keys.member("nsb", 0))
    return {i: keys.member("agent", i) for i in range(scn.vehicles)}
