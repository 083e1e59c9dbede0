"""What a policy client does with one decoded reply, whichever transport brought it (zenoh or stream).

    a reply the server could not tie to a request (BAD_REQUEST, request_id 0)  -> rejected: the server's reason
    a reply for another request (request_id or client_send differ)            -> rejected: stale, counted
    a reply with a status other than OK                                        -> PolicyReplyError(status)
    otherwise                                                                   -> the ActionChunk, stamped t_received
"""

from __future__ import annotations

from policy.transport.errors import PolicyReplyError
from policy.transport.wire import InferReply, Status
from runtime.contracts import ActionChunk, Observation


class RejectedReply(Exception):
    """This reply is not the answer to the request in flight; `stale` when it answers an older one."""

    def __init__(self, reason: str, stale: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.stale = stale


def chunk_from_reply(rep: InferReply, request_id: int, client_send: float, obs: Observation,
                     t_received: float) -> ActionChunk:
    """The chunk `rep` carries for request (request_id, client_send); RejectedReply or PolicyReplyError if none."""
    if rep.status == Status.BAD_REQUEST and rep.request_id == 0:
        raise RejectedReply(f"the server could not decode the request: {rep.error}")
    if rep.request_id != request_id or rep.client_send != client_send:
        raise RejectedReply(f"reply for request {rep.request_id}, not {request_id}: discarded as stale", stale=True)
    if rep.status != Status.OK:
        raise PolicyReplyError(f"policy server answered {rep.status.name}: {rep.error}", rep.status.name)
    return ActionChunk(t_obs=obs.t_obs, actions=rep.actions, model_id=rep.model_id, request_id=request_id,
                       infer_ms=rep.infer_ms, t_received=t_received)
