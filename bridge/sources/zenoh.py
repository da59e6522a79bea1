"""Frames from the simulator's zenoh video channel."""

from __future__ import annotations

import zenoh

from bridge import keys
from bridge.frame import Frame
from bridge.sources.base import FrameSource
from bridge.video import LinkStats, VideoSubscriber
from bridge.zenoh_config import ZenohConfig, open_session


class ZenohFrameSource(FrameSource):
    """Frames from the simulator's zenoh video channel (keeps only the newest)."""

    name = "zenoh"

    def __init__(
        self,
        config: ZenohConfig | None = None,
        *,
        vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
        session: zenoh.Session | None = None,
        gray: bool = False,
    ) -> None:
        self.config = config if config is not None else ZenohConfig.connector()
        self._own_session = session is None
        self._session = session if session is not None else open_session(self.config)
        try:
            self._sub = VideoSubscriber(self._session, vehicle_id, gray=gray)
        except Exception:
            if self._own_session:
                self._session.close()
            raise
        self._closed = False

    def read(self, timeout_s: float) -> Frame | None:
        if self._closed:
            return None
        return self._sub.read(timeout_s)

    @property
    def stats(self) -> LinkStats:
        return self._sub.stats

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._sub.close()
        if self._own_session:
            self._session.close()


__all__ = ["ZenohFrameSource"]
