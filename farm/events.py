"""The farm's events to every viewer: a fan-out of JSON messages over WebSockets.

Messages (DESIGN.md, "Farm request flow"): ``hello`` first on every connection (the last light
change: seq, light_key, lights), then ``node_ready`` as maps are stored and ``light_changed``
in the order changes were made.
"""

from __future__ import annotations

import asyncio
import logging

from starlette.websockets import WebSocket, WebSocketDisconnect

log = logging.getLogger("gimap.farm")

#: Event messages a WebSocket subscriber may fall behind by before events are dropped for it.
EVENT_BACKLOG = 1024


class EventHub:
    """Fan-out of JSON events to WebSocket subscribers; publish() is safe from any thread.

    A subscriber that falls EVENT_BACKLOG events behind loses the newer ones; each drop is
    counted and logged (the viewer re-locates on its next move, so nothing stays lost)."""

    def __init__(self):
        self.loop: asyncio.AbstractEventLoop | None = None
        self.queues: set[asyncio.Queue] = set()
        self.dropped = 0

    def publish(self, event: dict) -> None:
        if self.loop is None:
            return
        for q in list(self.queues):
            self.loop.call_soon_threadsafe(self._offer, q, event)

    def _offer(self, q: asyncio.Queue, event: dict) -> None:
        try:
            q.put_nowait(event)
        except asyncio.QueueFull:
            self.dropped += 1
            log.warning("dropped a %s event for a subscriber %d events behind (%d dropped in "
                        "all)", event.get("type"), q.qsize(), self.dropped)

    async def serve(self, ws: WebSocket, hello) -> None:
        """Send ``hello()``, then every event published, until the client goes. ``hello`` is
        read once the client is subscribed, so no event falls between the two."""
        await ws.accept()
        q: asyncio.Queue = asyncio.Queue(maxsize=EVENT_BACKLOG)
        self.queues.add(q)
        try:
            await ws.send_json({"type": "hello", **hello()})
            while True:
                await ws.send_json(await q.get())
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            self.queues.discard(q)
