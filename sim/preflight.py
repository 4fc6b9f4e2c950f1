"""What a process checks before it starts, and why a Zenoh session did not open: each
mistake one line that names the setting to change (a `StartupError`), in place of zenoh's
"Address already in use" or "Unable to connect to any of [...]" once seven processes
have started. `flotilla launch` checks every process's session before it starts any.

zenoh says the same for a router that is down, a password it refuses, a certificate
the client does not trust and a TLS port spoken to in plain TCP. Which one it was is
asked of the sockets (net.probe) once zenoh has failed, so a healthy start pays
nothing for it.
"""

from __future__ import annotations

import dataclasses
import errno
from collections.abc import Callable

import zenoh

from net import probe
from net.bus import ZenohBus
from net.session import ZenohConfig, open_session
from sim.fleet.netcfg import endpoints, zenoh_config
from sim.scenario import Scenario


class StartupError(Exception):
    """A process that cannot start: what is wrong, and the setting that would fix it."""

    def __init__(self, what: str, fix: str) -> None:
        super().__init__(f"{what} — {fix}")


@dataclasses.dataclass(frozen=True)
class Settings:
    """The names of the settings a process's endpoints and credentials came from."""

    listen: str = "network.port"
    connect: str = "network.connect"
    credentials: str = "security.credentials"

    @classmethod
    def of(cls, scn: Scenario, listen: list[str] | None, connect: list[str] | None) -> Settings:
        """For a process given `--listen` and `--connect` (or not) on its command line."""
        net = scn.network
        last = net.port + len(endpoints(scn)) - 1
        ports = f"network.port (this fleet listens on {net.port} .. {last})"
        creds = f"security.credentials ({scn.security.credentials})"
        return cls(
            "--listen" if listen else ports, "--connect" if connect else "network.connect", creds
        )


def owner(own: int | None, nsb: bool = False, vehicles: int = 0) -> str:
    """Who a session is, by its index in `sim.fleet.netcfg.endpoints` (`nsb`: of a fleet
    that the NSB process commands; `vehicles`: of a fleet of that many vehicle processes)."""
    if own is None or own == 0:
        return "a watcher" if own is None else "the plant"
    if vehicles and own > vehicles:
        return f"vehicle {own - 1 - vehicles}"
    return "the NSB process" if nsb else f"agent {own - 1}"


def check_listen(cfg: ZenohConfig, settings: Settings, who: str) -> None:
    """Every endpoint the session is to listen on can be listened on now."""
    for endpoint in cfg.listen:
        ep = probe.parse(endpoint)
        if ep is not None and ep.port != 0 and (err := probe.listen_error(ep)) is not None:
            raise _cannot_listen(endpoint, err, who, settings)


def _cannot_listen(endpoint: str, err: OSError, who: str, settings: Settings) -> StartupError:
    if err.errno == errno.EADDRINUSE:
        return StartupError(
            f"{endpoint}, where {who} listens, is already in use (by another fleet, or "
            f"{who} runs already)",
            f"change {settings.listen}",
        )
    return StartupError(
        f"{who} cannot listen on {endpoint}: {err.strerror or err}",
        f"change {settings.listen} or network.host",
    )


def open_bus(
    cfg: ZenohConfig,
    settings: Settings,
    who: str,
    opener: Callable[[ZenohConfig], ZenohBus] = ZenohBus.open,
) -> ZenohBus:
    """The session of `cfg`, or StartupError with the reason it cannot open."""
    check_listen(cfg, settings, who)
    try:
        return opener(cfg)
    except zenoh.ZError as e:
        raise refusal(cfg, str(e), settings, who) from None


def check_fleet(scn: Scenario) -> None:
    """Before `flotilla launch` starts anything: in peer mode every process's port is
    free; in client mode every process's session opens through the router (a
    millisecond each), so a password the router refuses for one role is found too."""
    settings = Settings.of(scn, None, None)
    nsb = scn.control.nsb_process
    if scn.network.mode == "peer":
        for own in range(len(endpoints(scn))):
            check_listen(zenoh_config(scn, own), settings, owner(own, nsb))
        return
    for own in (None, *range(len(endpoints(scn)))):
        open_bus(zenoh_config(scn, own), settings, owner(own, nsb)).close()


def refusal(cfg: ZenohConfig, error: str, settings: Settings, who: str) -> StartupError:
    """Why zenoh refused to open the session of `cfg`, having said `error`."""
    if "Address already in use" in error:
        return StartupError(
            f"an endpoint {who} listens on ({', '.join(cfg.listen)}) is already in use",
            f"change {settings.listen}",
        )
    if cfg.mode == "client" and (why := _router_refusal(cfg, settings)) is not None:
        return why
    return StartupError(
        f"{who} cannot open its Zenoh session: {error.splitlines()[0]}",
        f"check {settings.connect} and {settings.listen}",
    )


def _router_refusal(cfg: ZenohConfig, settings: Settings) -> StartupError | None:
    probed = [(e, ep) for e in cfg.connect if (ep := probe.parse(e)) is not None]
    errors = {e: probe.connect_error(ep) for e, ep in probed}
    up = [(e, ep) for e, ep in probed if errors[e] is None]
    if probed and not up:
        why = "; ".join(f"{e}: {err.strerror or err}" for e, err in errors.items() if err)
        return StartupError(
            f"no router can be reached ({why})",
            f"check {settings.connect}, and that `flotilla router` runs there",
        )
    if not up:
        return None
    endpoint, ep = up[0]
    if ep.protocol == "tls":
        if not probe.speaks_tls(ep):
            return StartupError(
                f"the router at {endpoint} does not speak TLS",
                f"use tcp/HOST:PORT in {settings.connect}, or start the router with "
                "security.tls_certificate and security.tls_private_key",
            )
        if cfg.tls_ca and (why := probe.certificate_error(ep, cfg.tls_ca)):
            return StartupError(
                f"the router at {endpoint} shows a certificate this process does not accept: {why}",
                f"security.tls_ca ({cfg.tls_ca}) must be the fleet's ca.pem, and "
                f"{settings.connect} must name the router as its certificate does "
                "(flotilla credentials --tls DIR --host NAME)",
            )
    elif probe.speaks_tls(ep):
        return StartupError(
            f"the router at {endpoint} speaks TLS",
            f"use tls/HOST:PORT in {settings.connect}, with security.tls_ca",
        )
    # The link is fine: the router refused the session itself, on its credentials.
    if cfg.user is None:
        return StartupError(
            f"the router at {endpoint} refused the session: it asks for credentials "
            "(authentication)",
            "run in secure mode: security.enabled=true and security.credentials",
        )
    if _opens(dataclasses.replace(cfg, user=None, password=None)):
        return StartupError(
            f"the router at {endpoint} is not in secure mode and refuses credentials",
            "start it with `flotilla router --scenario ...` and the same security "
            "settings, or drop security.enabled",
        )
    return StartupError(
        f"the router at {endpoint} refused the password of {cfg.user} (authentication failed)",
        f"{settings.credentials} must hold the line the router's file has for {cfg.user}",
    )


def _opens(cfg: ZenohConfig) -> bool:
    try:
        open_session(cfg).close()
    except zenoh.ZError:
        return False
    return True
