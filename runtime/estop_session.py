"""cogact-run's e-stop endpoint: a zenoh session of its own, listening on `estop.listen`, subscribed to the e-stop key.

Zenoh peers do not forward for each other (multicast and gossip scouting are off, runtime/zenoh_session.py), so a
`stop` published from a peer connected to the simulator or to cogact-serve never reached cogact-run. The operator's
e-stop publisher connects here instead, in every profile:

    estop.listen (default tcp/127.0.0.1:7448)  <-- peer: put("cogact/estop", "stop")

The session declares nothing but that subscriber, so a peer connected here can stop the arm and do nothing else (no
camera frames, no sim state, no policy). A `reset` is taken only with `estop.network_reset: true`, which the schema
allows only when every endpoint is mutual TLS (runtime/config/schema.py EStop); otherwise it is refused and the
refusal is logged. Opening fails with a message naming estop.listen when the port is taken (another cogact-run?):
a run never starts without its e-stop.
"""

from __future__ import annotations

from contextlib import ExitStack
from typing import Any, Callable, Sequence

from runtime.endpoint_access import exposure_problems
from runtime.estop import EStopLatch, ZenohEStop


class EStopEndpointError(RuntimeError):
    pass


def estop_config_with_listen(estop_cfg: Any, listen: Sequence[str] | None) -> Any:
    """`estop_cfg` with its listen endpoints replaced (cogact-run --estop-listen), checked by the same rules as the
    YAML (mutual TLS for network resets, no unauthenticated network endpoint unless allowed)."""
    if not listen:
        return estop_cfg
    from pydantic import ValidationError

    try:
        return type(estop_cfg).model_validate({**estop_cfg.model_dump(), "listen": list(listen)})
    except ValidationError as e:
        msgs = "; ".join(err.get("msg", "").removeprefix("Value error, ") for err in e.errors())
        raise EStopEndpointError(f"--estop-listen {' '.join(listen)}: {msgs}") from None


def open_estop_endpoint(estop_cfg: Any, resolve: Callable[[str], Any] | None, latch: EStopLatch, stack: ExitStack,
                        log: Callable[[str], None]) -> ZenohEStop:
    """Open the e-stop session on estop_cfg.listen with its subscriber; both are closed by `stack`."""
    from policy.transport.client import tls_settings  # zenoh: only when an e-stop endpoint opens
    from runtime.zenoh_session import open_session  # zenoh: only when an e-stop endpoint opens

    listen = list(estop_cfg.listen)
    if not estop_cfg.zenoh_key or not listen:
        raise EStopEndpointError("estop.listen and estop.zenoh_key must both be set: cogact-run does not start "
                                 "without a zenoh e-stop endpoint")
    tls = tls_settings(estop_cfg.tls, resolve)
    try:
        session = open_session(listen=listen, tls=tls)
    except Exception as e:  # zenoh reports a taken port or a bad certificate here
        raise EStopEndpointError(f"cannot listen for e-stops on estop.listen {', '.join(listen)}: {e} (another "
                                 f"cogact-run running? set estop.listen in the robot YAML or --estop-listen)") from None
    stack.callback(session.close)
    for problem in exposure_problems(listen, tls):  # only here when estop.allow_unauthenticated is set
        log(f"warning: e-stop endpoint reachable without access control (estop.allow_unauthenticated): {problem}")
    source = ZenohEStop(session, estop_cfg.zenoh_key, latch, accept_reset=estop_cfg.network_reset,
                        on_refused_reset=lambda msg: log(msg))
    stack.callback(source.close)
    reset = "zenoh 'reset' over mutual TLS" if estop_cfg.network_reset else "keyboard r or CAN only"
    log(f"e-stop: publish 'stop' on {estop_cfg.zenoh_key} via {', '.join(listen)} (reset: {reset})")
    return source
