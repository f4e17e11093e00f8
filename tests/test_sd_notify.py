"""sd_notify against a real datagram socket bound by the test as NOTIFY_SOCKET: the Notifier alone,
then the daemon as a subprocess (READY after the model, WATCHDOG from the main loop, STATUS, STOPPING)."""

from __future__ import annotations

import os
import socket
import threading
import time

import pytest
from test_daemon_harness import (
    DaemonProcess,
    build_silent_model,
    complete_out,
    field_fixtures,
    finished,
    no_daemon_outlives_its_test,  # noqa: F401 (autouse fixture)
    wait_until,
    write_config,
    write_field_tif,
    write_replay_csv,
)

from headland.edge.daemon.sd_notify import Notifier
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, free_udp_port


class NotifyListener:
    """The systemd side: a bound AF_UNIX datagram socket; every message with its arrival time."""

    def __init__(self, address: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            fields = dict(line.split("=", 1) for line in data.decode().split("\n"))
            self.messages.append((time.monotonic(), fields))

    def keys(self) -> list[str]:
        return [key for _, fields in self.messages for key in fields]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


@pytest.fixture
def listener(tmp_path):
    sock = NotifyListener(str(tmp_path / "notify.sock"))
    yield sock
    sock.close()


def test_without_notify_socket_nothing_is_sent():
    notifier = Notifier({})
    assert not notifier.enabled and notifier.send(READY="1") is False
    notifier.watchdog()  # no error, no socket


def test_messages_reach_the_socket_and_newlines_cannot_inject_keys(tmp_path, listener):
    notifier = Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    notifier.ready("idle")
    notifier.status("planning a\nREADY=1.tif")
    wait_until(lambda: len(listener.messages) == 2, 5)
    assert listener.messages[0][1] == {"READY": "1", "STATUS": "idle"}
    assert listener.messages[1][1] == {"STATUS": "planning a READY=1.tif"}
    notifier.close()


def test_abstract_socket_address():
    name = f"headland-test-{os.getpid()}"
    sock = NotifyListener(b"\0" + name.encode())
    try:
        Notifier({"NOTIFY_SOCKET": f"@{name}"}).ready("up")
        wait_until(lambda: sock.messages, 5)
        assert sock.messages[0][1]["READY"] == "1"
    finally:
        sock.close()


def test_watchdog_pings_are_rate_limited_and_only_for_this_process(tmp_path, listener):
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "400000"}
    notifier = Notifier(env)
    assert notifier.watchdog_s == 0.4
    for _ in range(50):  # a busy loop: one ping per quarter interval at most
        notifier.watchdog()
    time.sleep(0.15)
    notifier.watchdog()
    wait_until(lambda: len(listener.messages) >= 2, 5)
    time.sleep(0.1)
    assert listener.keys() == ["WATCHDOG", "WATCHDOG"]
    other = Notifier({**env, "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_s is None  # the variable was meant for another process of the unit


def test_daemon_tells_systemd_ready_watchdog_status_stopping(tmp_path, listener, tmp_path_factory):
    model = build_silent_model(tmp_path_factory.getbasetemp() / "daemon-model")
    (spec,), _ = field_fixtures(tmp_path_factory.getbasetemp() / "daemon-fields", valid=1)
    root = tmp_path / "data"
    write_replay_csv(tmp_path / "waypoints.csv", {"notified": spec})
    config = write_config(
        tmp_path / "edge.toml", root, {"model": model, "waypoints_csv": tmp_path / "waypoints.csv"}
    )
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "1000000"}
    daemon = DaemonProcess(config, tmp_path / "daemon.log", env)
    daemon.wait_for("^ready")
    wait_until(lambda: listener.keys().count("WATCHDOG") >= 2, 30)
    write_field_tif(tmp_path / "notified.tif", spec)
    os.rename(tmp_path / "notified.tif", root / "inbox" / "notified.tif")
    wait_until(lambda: any("1 done" in f.get("STATUS", "") for _, f in listener.messages), 120)
    assert daemon.stop() == 0
    wait_until(lambda: "STOPPING" in listener.keys(), 5)

    first = listener.messages[0][1]
    assert first["READY"] == "1" and first["STATUS"].startswith("idle; 0 done")
    log = daemon.text()
    assert log.index("silent.onnx loaded") < log.index("\nready")  # READY=1 only once the model is loaded
    keys = listener.keys()
    ready, stopping = keys.index("READY"), keys.index("STOPPING")
    done_status = next(i for i, (_, f) in enumerate(listener.messages) if "1 done" in f.get("STATUS", ""))
    assert ready == 0 and keys.index("WATCHDOG") > ready and keys[-2:] == ["STOPPING", "STATUS"]
    assert "WATCHDOG" in keys[ready + 1 : stopping] and ready < done_status
    assert (root / "done" / "notified.tif").is_file()


def test_watchdog_falls_silent_while_the_main_loop_is_stuck(tmp_path, listener, tmp_path_factory):
    """A rover that never answers blocks the upload's heartbeat wait: no pings meanwhile (a timer thread
    would keep pinging and hide the hang). The plan is kept; the input goes to failed/ at upload."""
    (spec,), _ = field_fixtures(tmp_path_factory.getbasetemp() / "daemon-fields", valid=1)
    root = tmp_path / "data"
    write_replay_csv(tmp_path / "waypoints.csv", {"silent rover": spec})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as mute:  # bound, never answers
        mute.bind((LOOPBACK, free_udp_port()))
        config = write_config(
            tmp_path / "edge.toml",
            root,
            {"waypoints_csv": tmp_path / "waypoints.csv"},
            upload={
                "to": f"udpout:{LOOPBACK}:{mute.getsockname()[1]}",
                "attempts": 1,
                "heartbeat_timeout_s": 2.0,
            },
        )
        env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "800000"}
        daemon = DaemonProcess(config, tmp_path / "daemon.log", env)
        daemon.wait_for("^ready")
        write_field_tif(tmp_path / "silent rover.tif", spec)
        os.rename(tmp_path / "silent rover.tif", root / "inbox" / "silent rover.tif")
        wait_until(lambda: finished(root, ["silent rover.tif"]), 120, daemon.text)
        time.sleep(0.5)
        assert daemon.stop() == 0
    log = daemon.text()
    assert "<4>[upload] heartbeat_timeout_s 2 is not well below the watchdog interval 0.8 s" in log
    pings = [t for t, f in listener.messages if "WATCHDOG" in f]
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert max(gaps) >= 1.9  # the 2 s heartbeat wait, without a ping
    assert sorted(gaps)[len(gaps) // 2] < 0.8  # otherwise a ping every quarter interval
    assert (root / "failed" / "silent rover.tif").is_file()
    error = (root / "failed" / "silent rover.tif.error.json").read_text()
    assert '"stage": "upload"' in error and "heartbeat" in error.lower()
    out = root / "out" / "silent rover"
    assert complete_out(out) and '"ok": false' in (out / "upload.json").read_text()
