"""An LLRP reader on loopback: llrpkit's emulator, with three fixes so it speaks LLRP 1.0.1.

llrpkit 0.3.0's :class:`LLRPEmulator` speaks the real protocol over TCP (binary frames, the
Impinj Octane extensions sllurp asks for: ImpinjPeakRSSI, ImpinjRFPhaseAngle), but it differs
from the specification in three places, each of which stops sllurp before any tag report:

1. It answers ``ENABLE_EVENTS_AND_REPORTS`` with an ``ERROR_MESSAGE`` (unsupported message);
   the message has no response in LLRP. :class:`SpecReader` ignores it silently.
2. It rejects ``DELETE_ROSPEC`` with ROSpecID 0 ("no ROSpec 0"); 0 means "all ROSpecs", and
   sllurp sends it on every connect. :class:`SpecReader` deletes them all and answers success.
3. It ignores the ``Immediate`` ROSpecStartTrigger and only starts a ROSpec on
   ``START_ROSPEC``; sllurp's ROSpec is immediate and never sends ``START_ROSPEC``.
   :class:`SpecReader` makes an immediate ROSpec active when it is enabled.

The emulator runs its asyncio loop in a thread. ``hop_table_mhz`` replaces the emulator's
ascending frequency hop table (the order a reader hops in is not ascending); ``drop()`` closes
the client's TCP connection as a reader that reboots would.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from llrpkit.emulator import LLRPEmulator
from llrpkit.emulator.core import EmulatedTag
from llrpkit.protocol import enums, messages, params


@dataclass(frozen=True)
class SentRead:
    """What the emulator put in one TagReportData."""

    epc: str
    t_us: int
    antenna: int
    channel_index: int
    seen_count: int
    impinj_rssi_cdbm: int | None
    phase: int | None

    @classmethod
    def of(cls, trd: Any) -> SentRead:
        custom = {type(c).__name__: c for c in trd.custom}
        rssi = custom.get("ImpinjPeakRSSI")
        phase = custom.get("ImpinjRFPhaseAngle")
        epc = trd.epc_parameter.epc
        return cls(
            epc=(epc if isinstance(epc, bytes) else epc.data).hex().upper(),
            t_us=trd.last_seen_timestamp_utc.microseconds,
            antenna=trd.antenna_id.antenna_id,
            channel_index=trd.channel_index.channel_index,
            seen_count=trd.tag_seen_count.tag_count,
            impinj_rssi_cdbm=None if rssi is None else rssi.rssi,
            phase=None if phase is None else phase.phase_angle,
        )


class SpecReader(LLRPEmulator):
    """llrpkit's emulator with the three deviations above corrected."""

    def __init__(self, *, hop_table_mhz: Sequence[float] | None = None, **kw: Any) -> None:
        super().__init__(**kw)
        self.hop_table_mhz = list(hop_table_mhz) if hop_table_mhz else None
        self.connections = 0
        #: every TagReportData sent: (EPC hex, LastSeenTimestampUTC us) -> the report
        self.sent: dict[tuple[str, int], SentRead] = {}

    async def _send(self, msg: Any, *, message_id: int = 0) -> None:
        if isinstance(msg, messages.RO_ACCESS_REPORT) and self._writer is not None:
            for trd in msg.tag_report_datas:
                read = SentRead.of(trd)
                self.sent[(read.epc, read.t_us)] = read
        await super()._send(msg, message_id=message_id)

    async def _handle_client(self, reader: Any, writer: Any) -> None:
        if self._writer is None:
            self.connections += 1
        await super()._handle_client(reader, writer)

    async def _handle_message(self, msg: Any) -> None:
        if isinstance(msg, messages.ENABLE_EVENTS_AND_REPORTS):
            return  # (1) no response in LLRP
        if isinstance(msg, messages.DELETE_ROSPEC) and msg.ro_spec_id == 0:
            self._rospecs.clear()  # (2) 0 = every ROSpec
            self._sync_reporting()
            await self._send(
                messages.DELETE_ROSPEC_RESPONSE(llrp_status=self._status_ok()),
                message_id=msg.message_id,
            )
            return
        await super()._handle_message(msg)
        if isinstance(msg, messages.ENABLE_ROSPEC):  # (3) an immediate ROSpec starts now
            entry = self._rospecs.get(msg.ro_spec_id)
            if entry is not None and entry[1] == "Enabled":
                trigger = entry[0].ro_boundary_spec.ro_spec_start_trigger
                if trigger.ro_spec_start_trigger_type == enums.ROSpecStartTriggerType.Immediate:
                    self._rospecs[msg.ro_spec_id] = (entry[0], "Active")
                    self._sync_reporting()

    def _capabilities_response(self) -> messages.GET_READER_CAPABILITIES_RESPONSE:
        response = super()._capabilities_response()
        if self.hop_table_mhz is not None:
            info = response.regulatory_capabilities.uhf_band_capabilities.frequency_information
            info.frequency_hop_tables = [
                params.FrequencyHopTable(
                    hop_table_id=1, frequency=[round(f * 1000) for f in self.hop_table_mhz]
                )
            ]
        return response


class ThreadedReader:
    """A :class:`SpecReader` on 127.0.0.1 (free port), its event loop in a daemon thread."""

    def __init__(self, tags: Sequence[EmulatedTag], **kw: Any) -> None:
        self.loop = asyncio.new_event_loop()
        self.emulator = SpecReader(host="127.0.0.1", port=0, tags=tags, **kw)
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def _call(self, coro: Any, timeout: float = 10.0) -> Any:
        future: Future[Any] = asyncio.run_coroutine_threadsafe(coro, self.loop)
        return future.result(timeout)

    def start(self) -> ThreadedReader:
        self._thread.start()
        self._call(self.emulator.start())
        return self

    @property
    def port(self) -> int:
        return int(self.emulator.port)

    def drop(self) -> None:
        """Close the client's connection (the reader reboots); it may connect again."""

        async def close() -> None:
            writer = self.emulator._writer
            if writer is not None:
                writer.transport.abort()

        self._call(close())

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._call(self.emulator.stop())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5.0)
