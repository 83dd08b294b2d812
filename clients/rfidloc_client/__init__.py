"""Typed Python client of the rfidloc service (REST, WebSocket stream, Zenoh).

The models are the service's own (:mod:`rfidloc.wire`, :mod:`rfidloc.api_models`, and
:mod:`rfidloc.sites`, imported only where a site document is used): one definition of each
message. Importing the package loads neither the estimation core nor scipy.
"""

from __future__ import annotations

from rfidloc_client._common import ApiError, Endpoint
from rfidloc_client.rest import AsyncRfidlocClient, RfidlocClient
from rfidloc_client.stream import Backoff, PoseBatch, PoseStream, StreamUnauthorised, SyncPoseStream

__all__ = [
    "ApiError",
    "AsyncRfidlocClient",
    "Backoff",
    "Endpoint",
    "PoseBatch",
    "PoseStream",
    "RfidlocClient",
    "StreamUnauthorised",
    "SyncPoseStream",
]
