"""The robot-side client: :mod:`tempovla_client.client`, re-exported (one copy, in the ``tempovla-client``
distribution under ``clients/python``, which tempovla's ``serve`` extra installs). New code can import
``tempovla_client`` directly."""

from tempovla_client.client import DEFAULT_URL, ChunkBroker, PolicyClient, check_speed  # noqa: F401 - re-exported
from tempovla_client.protocol import ProtocolError, RemoteError  # noqa: F401 - re-exported
