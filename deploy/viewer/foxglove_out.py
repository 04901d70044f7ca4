"""The viewer's Foxglove sinks on one private foxglove.Context (no SDK-global state): the
WebSocket server for a live Foxglove / Lichtblick and, with --record, an MCAP file (with
the recording's metadata record, raw_record.RECORDING_METADATA_NAME, when given)."""

from __future__ import annotations

from pathlib import Path

import foxglove

from .errors import ViewerError
from .foxglove_bridge import FoxgloveBridge, ResendOnSubscribe, for_live, for_record
from .raw_record import RECORDING_METADATA_NAME
from .state import ViewState


class FoxgloveOutputs:
    def __init__(self, state: ViewState, address: tuple[str, int] | None,
                 record: Path | None = None, metadata: dict[str, str] | None = None):
        self.context = foxglove.Context()
        self.server = None
        self.mcap = None
        # the bridge's channels before the sinks: with both, /map is two channels (one per
        # sink), and the SDK warns of a repeated topic only when a sink is up already
        self.bridge = FoxgloveBridge(state, self.context, live=address is not None,
                                     record=record is not None)
        if address is not None:
            host, port = address
            try:
                self.server = foxglove.start_server(
                    name="mrmap", host=host, port=port, context=self.context,
                    server_listener=ResendOnSubscribe(self.bridge.resend),
                    channel_filter=for_live)
            except RuntimeError as e:  # the SDK's FoxgloveError
                raise ViewerError(f"the Foxglove server cannot listen on {host}:{port} "
                                  f"({e}); pick another --foxglove HOST:PORT") from None
            self._host = host
        if record is not None:
            try:
                Path(record).parent.mkdir(parents=True, exist_ok=True)
                self.mcap = foxglove.open_mcap(str(record), allow_overwrite=True,
                                               context=self.context,
                                               channel_filter=for_record)
            except (OSError, RuntimeError) as e:
                if self.server is not None:
                    self.server.stop()
                raise ViewerError(f"cannot record into {record} ({e}); pick another "
                                  "--record FILE.mcap") from None
            if metadata:
                self.mcap.write_metadata(RECORDING_METADATA_NAME, dict(metadata))
        self.bridge.start()

    @property
    def url(self) -> str | None:
        if self.server is None:
            return None
        return f"ws://{self._host}:{self.server.port}"

    def close(self) -> None:
        self.bridge.close()
        if self.server is not None:
            self.server.stop()
        if self.mcap is not None:
            self.mcap.close()
