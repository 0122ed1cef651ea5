"""The demo relays the monitor's and the simulator's output to one terminal, a line at a time."""

from __future__ import annotations

import contextlib
import io
import threading
import time

from fdi_service.commands.demo import _relay


class _SlowTerminal(io.StringIO):
    """A terminal that takes its time over each piece of text, so the other relay runs then."""

    def write(self, text: str) -> int:
        written = super().write(text)
        if text != "\n":
            time.sleep(0.001)
        return written


def test_two_relays_never_split_each_others_lines():
    terminal = _SlowTerminal()
    streams = {p: io.StringIO("".join(f"line {i}\n" for i in range(50))) for p in ("[a]", "[b]")}
    with contextlib.redirect_stdout(terminal):
        relays = [threading.Thread(target=_relay, args=(s, p)) for p, s in streams.items()]
        for relay in relays:
            relay.start()
        for relay in relays:
            relay.join()
    lines = terminal.getvalue().splitlines()
    assert len(lines) == 100
    for prefix in streams:
        mine = [line for line in lines if line.startswith(prefix)]
        assert mine == [f"{prefix} line {i}" for i in range(50)]
