"""Who can reach a zenoh endpoint this process listens on, and the rule for exposing one.

A listen endpoint is *local* when only processes on this machine can connect to it: a loopback address
(127.0.0.0/8, ::1, localhost) or a unix socket. It is *access-controlled* when every peer must prove who it is:
mutual TLS (`tls/` or `quic/`, zenoh's `transport/link/tls` settings with `enable_mtls: true`, a root CA to check
client certificates against, and this side's certificate and key). Plain TLS without client certificates encrypts
but lets anyone in; plain TCP / UDP lets anyone in.

The rule (docs/transport.md, "Access control"): a listen endpoint that is neither local nor access-controlled is
refused, unless the operator allowed it explicitly (`cogact-serve --allow-unauthenticated`, or the robot YAML's
`allow_unauthenticated: true` of that section). Zenoh tells a subscriber nothing about the link a sample came
through, so one session is as open as its most open endpoint: mixing an mTLS endpoint with a plain network
endpoint in one session is the same as having no mTLS.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping, Sequence

TLS_PROTOCOLS = ("tls", "quic", "stream-tls")  # zenoh's TLS links, and the stream transport's (same settings)
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """'tcp/127.0.0.1:7447#iface=lo' -> ('tcp', '127.0.0.1'); '[::1]:7447' hosts without brackets."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        raise ValueError(f"endpoint {endpoint!r} is not PROTOCOL/ADDRESS (e.g. tcp/127.0.0.1:7447)")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):
        host = addr[1:].split("]", 1)[0]
    else:
        host = addr.rsplit(":", 1)[0] if ":" in addr else addr
    return proto.lower(), host


def is_local_endpoint(endpoint: str) -> bool:
    """Only processes on this machine can connect: a loopback address or a local socket kind."""
    try:
        proto, host = endpoint_host(endpoint)
    except ValueError:
        return False
    if proto in LOCAL_PROTOCOLS:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_mutual_tls(endpoint: str, tls: Mapping[str, object] | None) -> bool:
    """A tls/ or quic/ endpoint whose settings make every peer present a certificate signed by the root CA."""
    proto = endpoint.partition("/")[0].lower()
    if proto not in TLS_PROTOCOLS or not tls:
        return False
    return (tls.get("enable_mtls") is True and bool(tls.get("root_ca_certificate"))
            and bool(tls.get("listen_certificate")) and bool(tls.get("listen_private_key")))


def exposure_problems(listen: Sequence[str], tls: Mapping[str, object] | None) -> list[str]:
    """One line per listen endpoint that anyone on the network can use (neither local nor mutual TLS)."""
    problems = []
    for ep in listen:
        if is_local_endpoint(ep) or is_mutual_tls(ep, tls):
            continue
        if ep.partition("/")[0].lower() in TLS_PROTOCOLS:
            why = "TLS without client certificates (enable_mtls) lets anyone who can reach it in"
        else:
            why = "a plain endpoint on a network address lets anyone who can reach it in"
        problems.append(f"{ep}: {why}")
    return problems


def check_exposure(listen: Sequence[str], tls: Mapping[str, object] | None, what: str, allow: bool,
                   allow_name: str) -> list[str]:
    """Raise ValueError naming `allow_name` when an endpoint is exposed without access control and `allow` is off;
    with `allow` on, return the problems as warnings (empty when everything is local or mutual TLS)."""
    problems = exposure_problems(listen, tls)
    if problems and not allow:
        raise ValueError(f"{what} would be reachable from the network without access control: "
                         + "; ".join(problems)
                         + f". Use mutual TLS (tls/... with enable_mtls), a loopback address, or allow it "
                           f"explicitly with {allow_name}")
    return [f"{what} is reachable without access control: {p}" for p in problems]
