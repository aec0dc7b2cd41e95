"""The Zenoh transport: the only module besides the db that talks to zenoh.

Network policy: a session connects only to the endpoints it is given
(default ``tcp/127.0.0.1:7447``, the local db), with multicast scouting and
gossip off, so nothing leaves loopback unless a mission file says so.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Callable, Sequence

import zenoh

from uvms_common.errors import UvmsError

DEFAULT_PORT = 7447


class BusError(UvmsError):
    """The bus could not be reached or configured."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{int(port)}"


def make_config(*, mode: str = "client", connect: Sequence[str] = (),
                listen: Sequence[str] = ()) -> "zenoh.Config":
    """A Zenoh config with scouting off and explicit endpoints.

    Parameters
    ----------
    mode : {"client", "peer", "router"}
    connect : sequence of str
        Endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
    listen : sequence of str
        Endpoints to listen on (a router's own port).
    """
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    if mode == "client":
        # Retry the db for a while at start, then fail with a clear error.
        cfg.insert_json5("connect/timeout_ms", "5000")
        cfg.insert_json5("connect/exit_on_failure", "true")
    cfg.insert_json5("adminspace/enabled", "false")
    return cfg


def open_session(*, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 mode: str = "client") -> "zenoh.Session":
    """Open a Zenoh session, turning failures into :class:`BusError`."""
    try:
        return zenoh.open(make_config(mode=mode, connect=connect, listen=listen))
    except Exception as exc:  # zenoh raises ZError with the cause
        where = ", ".join(connect) if connect else ", ".join(listen)
        raise BusError(f"cannot open the bus at {where or 'default endpoints'}: {exc}") from None


def direct(fn):
    """Run ``fn`` on zenoh's receiving thread rather than a thread of its own.

    zenoh-python runs each subscriber's Python callback on a separate thread
    by default, which loses the order between samples of different keys (a
    lockstep step marker could overtake the data sent before it).  Direct
    callbacks keep the order of each link; ours only queue, so they do not
    hold up the network thread.
    """
    return zenoh.handlers.Callback(fn, indirect=False)


class _Handle:
    def __init__(self, obj):
        self._obj = obj

    def close(self):
        obj, self._obj = self._obj, None
        if obj is not None:
            try:
                obj.undeclare()
            except Exception:
                pass


class ZenohTransport:
    """:class:`uvms_common.bus.Transport` over a Zenoh session.

    Parameters
    ----------
    session : zenoh.Session
        An open session (the transport closes it on :meth:`close` if ``owned``).
    sender : str
        Attached to every put so a receiver can name the source of a payload
        it cannot decode.
    """

    def __init__(self, session: "zenoh.Session", *, sender: str = "", owned: bool = True):
        self.session = session
        self.sender = sender.encode()
        self.owned = owned
        self._handles: list[_Handle] = []
        self._lock = threading.Lock()

    @classmethod
    def connect(cls, endpoints: Sequence[str], *, sender: str = "") -> "ZenohTransport":
        return cls(open_session(connect=endpoints), sender=sender)

    def publisher(self, key: str) -> Callable[[bytes], None]:
        pub = self.session.declare_publisher(key)
        self._keep(pub)
        attachment = self.sender or None
        return lambda payload: pub.put(payload, attachment=attachment)

    def subscribe(self, keyexpr: str, callback):
        # Runs on zenoh's thread while it holds the GIL: keep it short (the
        # sender's name is read only when a payload is rejected, see
        # sender_name).
        def on_sample(sample):
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes(), sample.attachment)
            except Exception:  # never let a callback error reach zenoh's thread
                pass
            # Hand the GIL over now: the callback may have woken the app
            # thread, which would otherwise find the GIL still held here and
            # sleep again until this thread returns into zenoh.
            time.sleep(0)
        return self._keep(self.session.declare_subscriber(keyexpr, direct(on_sample)))

    def get(self, keyexpr: str, timeout: float = 2.0) -> list[tuple[str, bytes]]:
        out = []
        for reply in self.session.get(keyexpr, timeout=timeout):
            ok = reply.ok
            if ok is not None:
                out.append((str(ok.key_expr), ok.payload.to_bytes()))
        return out

    def token(self, keyexpr: str):
        return self._keep(self.session.liveliness().declare_token(keyexpr))

    def watch_tokens(self, keyexpr: str, callback: Callable[[str, bool], None]):
        def on_sample(sample):
            try:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                pass
        return self._keep(self.session.liveliness().declare_subscriber(
            keyexpr, direct(on_sample), history=True))

    def tokens(self, keyexpr: str, timeout: float = 1.0) -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(keyexpr, timeout=timeout)
                if r.ok is not None]

    def _keep(self, obj) -> _Handle:
        h = _Handle(obj)
        with self._lock:
            self._handles.append(h)
        return h

    def close(self) -> None:
        with self._lock:
            handles, self._handles = self._handles, []
        for h in handles:
            h.close()
        if self.owned:
            try:
                self.session.close()
            except Exception:
                pass
