"""Plausibility of a neighbour's ADMM packet, judged from what agent i knows itself.

A packet w_j→i = 2ρ s_j − z_j[i] (28) says, through w/ρ, where j's s spline is: at
consensus w/ρ = s, and in any case w/ρ − s_i is the fleet's disagreement on s over the
horizon, which the relaxed iteration makes small. A packet passes the schema and still
lies when a neighbour has a bug, a bad sensor or an attacker behind it; consensus would
then drag every vehicle toward it. Four rules, each in units of the path window s_T
(the widest s range a local problem may plan over, (23)), so that they hold for any
path length, speed and time step (the jump and rough rules rest in the first step's
rounds and after a new path, while the fleet regroups):

- *window*: ‖w/ρ − s_i‖∞ ≤ WINDOW · s_T. Honest packets stay within 0.07 s_T of the
  receiver's s, scattered starts included (docs/design.md, "Packets that lie").
- *jump*: ‖e − e_last‖∞ ≤ (JUMP + DRIFT · (r − 1)) · s_T for e = w/ρ − s_i and e_last
  that of the last accepted packet, r rounds ago: honest packets move by at most
  0.043 s_T a round. The allowance grows with r so that an honest neighbour's packets
  are accepted again after a rejection, however the fleet moved meanwhile. The same
  bound holds from the last packet received, when that one was rejected: an honest
  neighbour's packets move as little from one round to the next whether or not the
  last was believed, where a noisy one's differ by √2 σ in every coefficient, and so
  are rejected round after round (the allowance from the last accepted one alone grows
  until it lets such noise in every few rounds, and that kept it from isolation).
- *rough*: ‖Δ²(e − e_last)‖∞ ≤ ROUGH · (r − r_last) · s_T, Δ² the second difference
  along the horizon's coefficients and e_last that of the last packet received, r − r_last
  rounds ago: what an honest neighbour's disagreement does in a round is smooth along the
  horizon (second differences up to 0.036 s_T), where noise of σ gives them a standard
  deviation of √6 σ from an honest packet and √12 σ from a noisy one, so that noise too
  small for the jump rule is rejected from its first packet on.
- *frozen*: the same packet twice in a row. s grows every step, so an honest w never
  repeats.

A rejected packet leaves z_i[j] as it was, as a lost one does (29). A neighbour rejected
`suspect_rounds` rounds in a row is isolated for the rest of the run: agent i no longer
sends to it, waits for it or uses what it sends.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

WINDOW = 0.4
JUMP = 0.1
DRIFT = 0.05
ROUGH = 0.1


@dataclass(frozen=True)
class PacketChecks:
    """Whether agent i checks its neighbours' packets, and after how many rejections in
    a row it isolates one (`network.suspect_rounds`)."""

    enabled: bool = True
    suspect_rounds: int = 3


@dataclass(frozen=True)
class Trust:
    """What agent i remembers of neighbour j's packets."""

    last_w: np.ndarray | None = None  # the last packet received, accepted or not
    ref_e: np.ndarray | None = None  # w/ρ − s_i of the last accepted packet
    at: int = 0  # the round of the last accepted packet
    rejected: int = 0  # rejections in a row
    last_e: np.ndarray | None = None  # w/ρ − s_i of the last packet received
    last_at: int = 0  # and its round


def judge(
    w: np.ndarray, S: np.ndarray, trust: Trust, r: int, rho: float, s_T: float
) -> tuple[str | None, Trust]:
    """Why packet w from a neighbour in round r (counted over the run) is implausible
    (None if it is not), and what to remember of it. `S` is the receiver's own s spline
    on the same horizon."""
    e = w / rho - S

    def jumped(before: np.ndarray | None, at: int) -> bool:
        return (
            before is not None and np.max(np.abs(e - before)) > (JUMP + DRIFT * (r - at - 1)) * s_T
        )

    def rough(before: np.ndarray, at: int) -> bool:
        return np.max(np.abs(np.diff(e - before, 2))) > ROUGH * (r - at) * s_T

    if trust.last_w is not None and np.array_equal(w, trust.last_w):
        reason = "frozen"
    elif np.max(np.abs(e)) > WINDOW * s_T:
        reason = "window"
    elif trust.ref_e is not None and (
        jumped(trust.ref_e, trust.at) or (trust.rejected and jumped(trust.last_e, trust.last_at))
    ):
        reason = "jump"
    elif (
        trust.ref_e is not None and trust.last_e is not None and rough(trust.last_e, trust.last_at)
    ):
        reason = "rough"
    else:
        return None, Trust(w, e, r, 0, e, r)
    return reason, replace(trust, last_w=w, rejected=trust.rejected + 1, last_e=e, last_at=r)


def isolation(j: int, mem, k: int) -> str:
    """The line that names an isolated neighbour; `mem` is the isolating agent's Memory."""
    reason = mem.rejected.get(j, "implausible")
    n = mem.trust[j].rejected
    return f"isolates agent {j} at step {k}: {n} implausible packets in a row (last: {reason})"


def describe(reason: str, j: int, w: np.ndarray, S: np.ndarray, rho: float, s_T: float) -> str:
    """One line on a rejected packet, for the drop log."""
    off = float(np.max(np.abs(w / rho - S)))
    what = {
        "frozen": "the same packet as its last",
        "window": f"an s {off:.3g} m from ours (more than {WINDOW * s_T:.3g} m)",
        "jump": "an s that jumped beyond what a round allows",
        "rough": "an s whose change since its last packet is not smooth",
    }[reason]
    return f"agent {j} sent {what}"
