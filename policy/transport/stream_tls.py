"""TLS for the stream transport, from the same settings the zenoh transport takes (tls.yaml / policy.tls):

    root_ca_certificate   the CA that signed the peer's certificate (server: of the clients, with enable_mtls)
    listen_certificate, listen_private_key     the server's certificate and key
    connect_certificate, connect_private_key   the client's certificate and key (needed when the server has mTLS)
    enable_mtls           the server requires a client certificate signed by root_ca_certificate

Python's ssl module, TLS 1.2 or newer. The client checks the server certificate against the CA and its name against
the host it connects to, as zenoh's TLS link does by default.
"""

from __future__ import annotations

import ssl
from collections.abc import Mapping


def _path(tls: Mapping[str, object], key: str) -> str:
    value = tls.get(key)
    return str(value) if value else ""


def server_context(tls: Mapping[str, object]) -> ssl.SSLContext:
    """A server context; ValueError naming the missing setting."""
    cert, key = _path(tls, "listen_certificate"), _path(tls, "listen_private_key")
    if not cert or not key:
        raise ValueError("stream-tls listen needs listen_certificate and listen_private_key in the TLS settings")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_cert_chain(cert, key)
    if tls.get("enable_mtls") is True:
        ca = _path(tls, "root_ca_certificate")
        if not ca:
            raise ValueError("enable_mtls needs root_ca_certificate (the CA of the client certificates)")
        ctx.load_verify_locations(ca)
        ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


def client_context(tls: Mapping[str, object]) -> ssl.SSLContext:
    """A client context that verifies the server against root_ca_certificate and presents the client pair."""
    ca = _path(tls, "root_ca_certificate")
    if not ca:
        raise ValueError("stream-tls needs root_ca_certificate (the CA of the server's certificate)")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_verify_locations(ca)
    cert, key = _path(tls, "connect_certificate"), _path(tls, "connect_private_key")
    if cert and key:
        ctx.load_cert_chain(cert, key)
    return ctx
