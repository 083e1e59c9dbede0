"""Policy server and clients over eclipse-zenoh, and the binary wire format between them (docs/transport.md)."""

from policy.transport.client import (
    InProcessPolicyClient,
    ZenohPolicyClient,
    client_from_config,
    open_client_session,
    tls_settings,
)
from policy.transport.errors import PolicyError, PolicyReplyError, PolicyTimeout, PolicyUnavailable
from policy.transport.keys import infer_key, meta_key
from policy.transport.server import PolicyServer

__all__ = [
    "InProcessPolicyClient", "PolicyError", "PolicyReplyError", "PolicyServer", "PolicyTimeout",
    "PolicyUnavailable", "ZenohPolicyClient", "client_from_config", "infer_key", "meta_key", "open_client_session",
    "tls_settings",
]
