"""A policy behind a websocket, in openpi's protocol: ``fabrivla-rl serve`` and its request checks.

* :mod:`~fabrivla_rl.serving.wire`: openpi's msgpack-with-numpy encoding, byte for byte;
* :mod:`~fabrivla_rl.serving.requests`: what a request must hold, checked before the policy runs;
* :mod:`~fabrivla_rl.serving.server`: :class:`PolicyServer` (one query or a batch of them, with
  JCAC's radii, the comparable risk and the context-shift flag) and the websocket loop.
"""

from fabrivla_rl.serving.requests import RequestError, RequestSpec
from fabrivla_rl.serving.server import PolicyServer, serve

__all__ = ["PolicyServer", "RequestError", "RequestSpec", "serve"]
