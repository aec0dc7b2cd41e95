"""The Zenoh transport's wait (apps.bus.ChannelWaker), on a real router on 127.0.0.1."""

from __future__ import annotations

import threading
import time

import pytest

from apps import bus
from uvms_common import bus as keys
from uvms_common import messages
from uvms_common.app import App, AppRuntime, Sub
from tests.conftest import wait_for

pytestmark = pytest.mark.integration

KEY = "uvms/wk/PING"


@pytest.fixture
def router(port):
    r = bus.open_session(mode="router", listen=[bus.endpoint(port)])
    yield port
    r.close()


@pytest.fixture
def session(router):
    s = bus.open_session(connect=[bus.endpoint(router)])
    yield s
    s.close()


@pytest.fixture
def other(router):
    s = bus.open_session(connect=[bus.endpoint(router)])
    yield s
    s.close()


@pytest.fixture
def waker(session):
    w = bus.ChannelWaker(session, KEY)
    yield w
    w.close()


def publish_when_subscribed(other, payload: bytes, attachment: bytes | None = None):
    """Put ``payload`` on KEY once the router has routed the waker's subscription."""
    pub = other.declare_publisher(KEY)
    wait_for(lambda: pub.matching_status.matching, what="the waker's subscription")
    pub.put(payload, attachment=attachment)
    return pub


def test_wait_times_out_with_false(waker):
    started = time.monotonic()
    assert waker.wait(0.2) is False
    assert time.monotonic() - started >= 0.19


@pytest.mark.parametrize("timeout", [0.0, -1.0])
def test_wait_without_time_does_not_block(waker, timeout):
    assert waker.wait(timeout) is False


def test_set_from_another_thread_wakes_the_waiter(waker):
    result = []
    t = threading.Thread(target=lambda: result.append(waker.wait(30.0)))
    t.start()
    # Armed means it is about to block, or blocks, in the channel.
    wait_for(lambda: waker._gen == 1, what="the waiter to arm")   # noqa: SLF001
    waker.set()
    wait_for(lambda: result, timeout=5.0, what="the waiter to wake")
    assert result == [True]
    t.join(5)


def test_a_wake_before_the_wait_is_not_lost(waker):
    waker.set()
    assert waker.wait(30.0) is True


def test_fast_key_samples_reach_the_route_callback_with_their_sender(waker, other):
    got = []
    waker.route(lambda key, payload, sender: got.append((key, payload, keys.sender_name(sender))))
    publish_when_subscribed(other, b"hello", attachment=b"pinger")
    wait_for(lambda: waker.wait(0.5) and got, timeout=10.0, what="the sample")
    assert got == [(KEY, b"hello", "pinger")]


def test_wakes_stay_inside_the_session(waker, session, other):
    seen, ended = [], []
    other.declare_subscriber(KEY, bus.direct(lambda s: seen.append(s.payload.to_bytes())))
    other.declare_subscriber(KEY + "_END", bus.direct(lambda s: ended.append(1)))
    end = session.declare_publisher(KEY + "_END")
    wait_for(lambda: end.matching_status.matching, what="the other session's subscriptions")
    for _ in range(5):
        waker.set()
    assert waker.wait(1.0) is True
    # Sent after the wakes on the same link: once it is in, a wake that had
    # left the session would be in too.
    end.put(b"end")
    wait_for(lambda: ended, what="the end marker")
    assert seen == []


def test_an_earlier_waits_timeout_does_not_end_a_later_wait(waker, other):
    """The timer of a wait that mail ended fires later; the next wait ignores it."""
    waker.route(lambda *a: None)
    pub = other.declare_publisher(KEY)
    wait_for(lambda: pub.matching_status.matching, what="the waker's subscription")
    threading.Timer(0.05, lambda: pub.put(b"mail")).start()
    assert waker.wait(0.3) is True          # ended by the mail; its timer still runs
    started = time.monotonic()
    assert waker.wait(1.0) is False         # not ended by the first wait's timer at 0.3 s
    assert time.monotonic() - started >= 0.95


def test_close_ends_the_timer_thread(session):
    w = bus.ChannelWaker(session, KEY)
    w.close()
    w._timer.join(5)   # noqa: SLF001
    assert not w._timer.is_alive()   # noqa: SLF001
    w.set()                         # harmless once closed


class Echo(App):
    NAME = "echo"
    SUBSCRIBES = (Sub("PING", "double", wake=True), Sub("DATA", "double"))
    DEFAULTS = {"mode": "mail", "app_tick": 1.0, "db_timeout": 0.0}

    def on_startup(self, config):
        self.seen = []

    def on_new_mail(self, mail):
        self.seen.extend((m.name, m.value) for m in mail if not m.initial)
        if any(m.name == "PING" and m.value == 3.0 for m in mail):
            self.request_stop()


def test_mail_mode_app_waits_in_the_channel_and_keeps_data_before_its_wake(router, other):
    rt = AppRuntime(Echo, transport=bus.ZenohTransport.connect([bus.endpoint(router)],
                                                               sender="echo"),
                    community="wk")
    app = rt.start()
    assert isinstance(rt._wake, bus.ChannelWaker) and rt._wake.keyexpr == KEY   # noqa: SLF001
    ping, data = other.declare_publisher(KEY), other.declare_publisher("uvms/wk/DATA")
    wait_for(lambda: ping.matching_status.matching and data.matching_status.matching,
             what="the app's subscriptions")
    done = threading.Thread(target=rt.run)
    done.start()
    for i in (1.0, 2.0, 3.0):
        data.put(messages.encode("double", 10 * i, time=0.0, source="t", seq=int(i)))
        ping.put(messages.encode("double", i, time=0.0, source="t", seq=int(i)))
    done.join(10)
    assert not done.is_alive()
    # Every DATA published before a PING was delivered with or before it.
    for i in (1.0, 2.0, 3.0):
        assert app.seen.index(("DATA", 10 * i)) < app.seen.index(("PING", i))
    rt.transport.close()
