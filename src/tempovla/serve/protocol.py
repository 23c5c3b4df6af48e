"""The wire format of ``tempovla serve``: :mod:`tempovla_client.protocol`, re-exported (one copy, in the
``tempovla-client`` distribution under ``clients/python``, which tempovla's ``serve`` extra installs)."""

from tempovla_client.protocol import (  # noqa: F401 - re-exported
    ERROR_CODES,
    MAX_FRAME_BYTES,
    PROTOCOL_VERSION,
    ProtocolError,
    RemoteError,
    error_message,
    infer_request,
    pack,
    unpack,
    wire_logger,
)
