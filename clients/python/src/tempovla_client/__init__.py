"""``tempovla-client``: the robot side of ``tempovla serve`` (numpy, msgpack and websockets only; no tempovla).

* :class:`PolicyClient`: ``infer(obs, instruction, speed) -> (H, D)`` action chunks, with reconnects;
* :class:`ChunkBroker`: one action per control tick from those chunks (k per query, prefetch, speed changes);
* :mod:`tempovla_client.protocol`: the wire format (msgpack maps, typed numpy arrays), shared with the server.

The protocol is specified in tempovla's ``docs/serve.md``; this package and the server are held to it.
"""

from tempovla_client.client import DEFAULT_URL, ChunkBroker, PolicyClient
from tempovla_client.protocol import PROTOCOL_VERSION, ProtocolError, RemoteError

__version__ = "0.1.0"
__all__ = ["DEFAULT_URL", "PROTOCOL_VERSION", "ChunkBroker", "PolicyClient", "ProtocolError", "RemoteError"]
