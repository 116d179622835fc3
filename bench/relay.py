"""A user-space TCP relay with injectable delay and cuts (this kernel has no netem).

``python bench/relay.py LISTEN_HOST:PORT TARGET_HOST:PORT`` forwards every connection. Lines
on stdin change it while it runs: ``delay S`` (each direction, order kept), ``cut`` (stop
forwarding both ways: data waits in the socket buffers, like a dead link; Zenoh's lease
then closes the session), ``uncut``. It prints ``ok <line>`` after each change.
"""

from __future__ import annotations

import asyncio
import sys
import time


class Relay:
    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.delay_s = 0.0
        self.open = asyncio.Event()
        self.open.set()

    async def pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[float, bytes | None]] = asyncio.Queue()

        async def send() -> None:
            while True:
                due, data = await queue.get()
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                await self.open.wait()
                if data is None:
                    break
                writer.write(data)
                await writer.drain()
            writer.close()

        sender = asyncio.create_task(send())
        try:
            while True:
                await self.open.wait()
                data = await reader.read(65536)
                if not data:
                    break
                await self.open.wait()
                queue.put_nowait((time.monotonic() + self.delay_s, data))
        except (ConnectionError, OSError):
            pass
        queue.put_nowait((time.monotonic() + self.delay_s, None))
        try:
            await sender
        except (ConnectionError, OSError):
            pass

    async def handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        await self.open.wait()
        try:
            ur, uw = await asyncio.open_connection(*self.target)
        except OSError:
            w.close()
            return
        await asyncio.gather(self.pump(r, uw), self.pump(ur, w), return_exceptions=True)


async def main() -> None:
    lh, lp = sys.argv[1].rsplit(":", 1)
    th, tp = sys.argv[2].rsplit(":", 1)
    relay = Relay((th, int(tp)))
    server = await asyncio.start_server(relay.handle, lh, int(lp))
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    async with server:
        while line := (await reader.readline()).decode().strip():
            cmd, *arg = line.split()
            if cmd == "delay":
                relay.delay_s = float(arg[0])
            elif cmd == "cut":
                relay.open.clear()
            elif cmd == "uncut":
                relay.open.set()
            print(f"ok {line}", flush=True)


if __name__ == "__main__":
    asyncio.run(main())
