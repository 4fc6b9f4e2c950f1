"""Secure mode: who may connect (Zenoh user/password) and what each may do (the router's
access control), for one fleet.

Each process authenticates with its role's name: `plant`, `agent-<i>` (vehicle i's
controller, the MPC or the distributed NSB variant), `vehicle-<i>` (vehicle i's own
process, where the fleet runs without a plant), `nsb` (the central NSB controller,
where it replaces the agents), `observer` (logger, launcher, `flotilla record`, tools
that only watch), or `operator` (`flotilla mission`, the one user that may change a
running fleet's mission). The router lets each one publish only its
own keys and subscribe only to what it reads; everything else is denied, so a process
that publishes on another agent's key is dropped at the router. The credentials file
is Zenoh's own dictionary format, one `user:password` per line: the router reads all of
it, every other process only its own line.
"""

from __future__ import annotations

import secrets
from pathlib import Path

PUBLISH = ("put", "liveliness_token")
READ = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
ANSWER = ("declare_queryable", "reply")  # a queryable on the process's own key
ASK = ("query",)
EVERYTHING = (
    "put",
    "delete",
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


# The central NSB controller (agents.nsb_process), where it replaces the agents.
NSB_USER = "nsb"
# `flotilla mission`: it alone publishes on the mission key. A credentials file made
# before it existed still runs its fleet: the loader does not ask for its password.
OPERATOR_USER = "operator"


def agent_user(i: int) -> str:
    return f"agent-{i}"


def vehicle_user(i: int) -> str:
    return f"vehicle-{i}"


def users(agents: int, vehicles: bool = False) -> list[str]:
    """The users whose passwords a fleet's processes need: with `vehicles` (a fleet of
    vehicle processes, `network.timing = "clock"`), vehicle i's too. A credentials file
    made before the vehicle users existed still runs a fleet with a plant."""
    own = [vehicle_user(i) for i in range(agents)] if vehicles else []
    return ["plant", *(agent_user(i) for i in range(agents)), *own, NSB_USER, "observer"]


def all_users(agents: int) -> list[str]:
    """Every user a fleet's router knows: the processes' (vehicles' included) and the
    operator."""
    return [*users(agents, vehicles=True), OPERATOR_USER]


def read_credentials(path: str | Path) -> dict[str, str]:
    """user → password; a malformed line raises ValueError naming it."""
    out: dict[str, str] = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user.strip() or not password:
            raise ValueError(f"{path}:{n}: expected user:password")
        out[user.strip()] = password
    return out


def new_credentials(agents: int) -> str:
    """A credentials file with a fresh random password for every role of a fleet."""
    return "".join(f"{u}:{secrets.token_urlsafe(18)}\n" for u in all_users(agents))


def _rule(rid: str, messages: tuple[str, ...], keys: list[str], flow: str = "ingress") -> dict:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def fleet_acl(fleet: str, agents: int) -> dict:
    """The router's `access_control` section for a fleet of `agents` agents."""
    p = f"flotilla/{fleet}"
    rules = [
        _rule(
            "plant-publish",
            PUBLISH,
            [f"{p}/state/*", f"{p}/status/*", f"{p}/alive/plant/0", f"{p}/health/plant/0"],
        ),
        _rule(
            "plant-read",
            READ,
            [f"{p}/cmd/*", f"{p}/metrics/*", f"{p}/alive/**", f"{p}/mission"],
        ),
        # A resumed plant asks the agents for the commands its predecessor may have missed.
        _rule("plant-ask", ASK, [f"{p}/spline/*", f"{p}/hello/**"]),
        # The handshake (net.hello): each process answers for itself, asks everyone.
        _rule("plant-answer", ANSWER, [f"{p}/hello/plant/0"]),
        # The logger, and `flotilla record` (role `observer`): their tokens and reports.
        _rule(
            "observer-publish",
            PUBLISH,
            [
                f"{p}/alive/logger/*",
                f"{p}/health/logger/*",
                f"{p}/alive/observer/*",
                f"{p}/health/observer/*",
            ],
        ),
        _rule("observer-read", READ, [f"{p}/**"]),
        # The operator learns the fleet's step from the plant's report and who is up.
        _rule("operator-publish", PUBLISH, [f"{p}/mission"]),
        _rule("operator-read", READ, [f"{p}/health/plant/0", f"{p}/alive/**"]),
        # Routing to subscribers is the router's egress: whatever a sender was allowed
        # to publish may reach whoever was allowed to subscribe.
        _rule("deliver", EVERYTHING, [f"{p}/**"], flow="egress"),
    ]
    subjects = [
        {"id": "plant", "usernames": ["plant"]},
        {"id": "observer", "usernames": ["observer"]},
        {"id": OPERATOR_USER, "usernames": [OPERATOR_USER]},
        {"id": "everyone", "usernames": all_users(agents)},
    ]
    policies = [
        {
            "id": "plant",
            "rules": ["plant-publish", "plant-read", "plant-ask", "plant-answer"],
            "subjects": ["plant"],
        },
        {
            "id": "observer",
            "rules": ["observer-publish", "observer-read"],
            "subjects": ["observer"],
        },
        {
            "id": OPERATOR_USER,
            "rules": ["operator-publish", "operator-read"],
            "subjects": [OPERATOR_USER],
        },
        {"id": "deliver", "rules": ["deliver"], "subjects": ["everyone"]},
    ]
    # The NSB process reads every vehicle's state and commands every vehicle, as the
    # plant does the other way round; nothing of the agents' ADMM.
    rules += [
        _rule(
            "nsb-publish",
            PUBLISH,
            [f"{p}/cmd/*", f"{p}/metrics/*", f"{p}/alive/nsb/0", f"{p}/health/nsb/0"],
        ),
        _rule("nsb-read", READ, [f"{p}/state/*", f"{p}/alive/**"]),
        _rule("nsb-answer", ANSWER, [f"{p}/hello/nsb/0"]),
        _rule("nsb-ask", ASK, [f"{p}/hello/**"]),
    ]
    subjects.append({"id": NSB_USER, "usernames": [NSB_USER]})
    nsb = ["nsb-publish", "nsb-read", "nsb-answer", "nsb-ask"]
    policies.append({"id": NSB_USER, "rules": nsb, "subjects": [NSB_USER]})
    for i in range(agents):
        u = agent_user(i)
        rules += [
            _rule(
                f"{u}-publish",
                PUBLISH,
                [
                    f"{p}/admm/{i}/*",
                    f"{p}/estimate/{i}/*",
                    f"{p}/cmd/{i}",
                    f"{p}/metrics/{i}",
                    f"{p}/alive/agent/{i}",
                    f"{p}/health/agent/{i}",
                    # In clock mode (net.clock): its part in agreeing the fleet's epoch.
                    f"{p}/epoch/agent/{i}",
                ],
            ),
            # Every command: the separation plans against every vehicle's last plan.
            # What is addressed to it only, of the ADMM and of the distributed NSB's
            # estimates (agents.nsb_process.NsbAgentNode).
            _rule(
                f"{u}-read",
                READ,
                [
                    f"{p}/state/{i}",
                    f"{p}/admm/*/{i}",
                    f"{p}/estimate/*/{i}",
                    f"{p}/cmd/*",
                    f"{p}/alive/**",
                    f"{p}/mission",
                    f"{p}/epoch/**",
                ],
            ),
            # Rejoining: agent i hands out its own last plan and asks for the others'.
            _rule(
                f"{u}-answer",
                ANSWER,
                [f"{p}/spline/{i}", f"{p}/hello/agent/{i}", f"{p}/epoch/agent/{i}"],
            ),
            _rule(f"{u}-ask", ASK, [f"{p}/spline/*", f"{p}/hello/**", f"{p}/epoch/**"]),
        ]
        subjects.append({"id": u, "usernames": [u]})
        own = [f"{u}-publish", f"{u}-read", f"{u}-answer", f"{u}-ask"]
        policies.append({"id": u, "rules": own, "subjects": [u]})
    for i in range(agents):
        own, subject, policy = _vehicle(p, i)
        rules += own
        subjects.append(subject)
        policies.append(policy)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _vehicle(p: str, i: int) -> tuple[list[dict], dict, dict]:
    """Vehicle i's process, where the fleet runs without a plant: it says what vehicle i
    is and did (its state to its agent, its trace to the observer) and flies the
    commands of agent i only; it takes part in the epoch and the handshake. Its rules,
    subject and policy."""
    u = vehicle_user(i)
    own = [
        _rule(
            f"{u}-publish",
            PUBLISH,
            [
                f"{p}/state/{i}",
                f"{p}/trace/{i}",
                f"{p}/status/{i}",
                f"{p}/health/vehicle/{i}",
                f"{p}/alive/vehicle/{i}",
                f"{p}/epoch/vehicle/{i}",
            ],
        ),
        _rule(
            f"{u}-read",
            READ,
            [f"{p}/cmd/{i}", f"{p}/mission", f"{p}/epoch/**", f"{p}/alive/**"],
        ),
        _rule(f"{u}-answer", ANSWER, [f"{p}/hello/vehicle/{i}", f"{p}/epoch/vehicle/{i}"]),
        _rule(f"{u}-ask", ASK, [f"{p}/hello/**", f"{p}/epoch/**"]),
    ]
    policy = {"id": u, "rules": [r["id"] for r in own], "subjects": [u]}
    return own, {"id": u, "usernames": [u]}, policy
