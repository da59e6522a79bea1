"""The one zenoh configuration helper: loopback only, scouting off, explicit endpoints."""

from __future__ import annotations

import argparse
import json
import socket
from pathlib import Path

import pytest

from bridge.errors import LinkConfigError, ZenohSessionError
from bridge.zenoh_config import (
    ZenohConfig,
    ZenohEndpoints,
    free_tcp_port,
    open_session,
    parse_endpoint,
)


@pytest.mark.parametrize(
    ("text", "canonical"),
    [
        ("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7447"),
        ("127.0.0.1:7447", "tcp/127.0.0.1:7447"),
        ("tcp/127.3.4.5:1", "tcp/127.3.4.5:1"),
        ("tcp/[::1]:7447", "tcp/[::1]:7447"),
    ],
)
def test_good_endpoints(text: str, canonical: str) -> None:
    assert parse_endpoint(text) == canonical


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("udp/127.0.0.1:7447", "only tcp"),
        ("tcp/0.0.0.0:7447", "wildcard"),
        ("tcp/[::]:7447", "wildcard"),
        ("tcp/0.0.0.0:7447", "never"),
        ("tcp/192.168.1.2:7447", "not a loopback"),
        ("tcp/localhost:7447", "host names need allow_remote"),
        ("tcp/127.0.0.1", "explicit port"),
        ("tcp/127.0.0.1:0", "1..65535"),
        ("tcp/127.0.0.1:70000", "1..65535"),
        ("tcp/127.0.0.1:http", "not a number"),
        ("tcp/127.0.0.1:7447#iface=lo", "options"),
        ("", "expected"),
    ],
)
def test_bad_endpoints(text: str, match: str) -> None:
    with pytest.raises(LinkConfigError, match=match):
        parse_endpoint(text)


def test_remote_addresses_need_an_explicit_opt_in() -> None:
    cfg = ZenohConfig(connect=("tcp/192.168.1.2:7447",), allow_remote=True)
    assert cfg.connect == ("tcp/192.168.1.2:7447",)
    with pytest.raises(LinkConfigError, match="wildcard"):
        ZenohConfig(listen=("tcp/0.0.0.0:7447",), allow_remote=True)


def test_zenoh_config_written_by_the_helper() -> None:
    conn = ZenohConfig.connector(7000).to_zenoh()

    def get(cfg: object, key: str) -> object:
        return json.loads(cfg.get_json(key))  # type: ignore[attr-defined]

    assert get(conn, "scouting/multicast/enabled") is False
    assert get(conn, "scouting/gossip/enabled") is False
    assert get(conn, "listen/endpoints") == []
    assert get(conn, "connect/endpoints") == ["tcp/127.0.0.1:7000"]
    assert get(conn, "mode") == "peer"
    assert get(conn, "transport/shared_memory/enabled") is False
    lst = ZenohConfig.listener(7001).to_zenoh()
    assert get(lst, "listen/endpoints") == ["tcp/127.0.0.1:7001"]
    assert get(lst, "connect/endpoints") == []
    assert ZenohEndpoints is ZenohConfig


def test_config_validation() -> None:
    with pytest.raises(LinkConfigError, match="at least one"):
        ZenohConfig()
    with pytest.raises(LinkConfigError, match="mode"):
        ZenohConfig.connector(mode="satellite")
    with pytest.raises(LinkConfigError, match="client"):
        ZenohConfig(listen=("tcp/127.0.0.1:1",), mode="client")
    with pytest.raises(LinkConfigError, match="retry_period_init_ms"):
        ZenohConfig.connector(retry_period_init_ms=0)


def test_from_mapping_and_toml(tmp_path: Path) -> None:
    cfg = ZenohConfig.from_mapping({"listen": ["tcp/127.0.0.1:7447"], "mode": "peer"})
    assert cfg.listen == ("tcp/127.0.0.1:7447",) and cfg.connect == ()
    assert ZenohConfig.from_mapping({"connect": "127.0.0.1:9"}).connect == ("tcp/127.0.0.1:9",)
    with pytest.raises(LinkConfigError, match="listn"):
        ZenohConfig.from_mapping({"listn": []})
    with pytest.raises(LinkConfigError, match="allow_remote"):
        ZenohConfig.from_mapping({"connect": ["tcp/127.0.0.1:9"], "allow_remote": "yes"})
    with pytest.raises(LinkConfigError, match="zenoh.connect"):
        ZenohConfig.from_mapping({"connect": 7447})
    path = tmp_path / "c.toml"
    path.write_text('[zenoh]\nconnect = ["tcp/127.0.0.1:7555"]\n')
    assert ZenohConfig.from_toml(path).connect == ("tcp/127.0.0.1:7555",)
    path.write_text("[zenoh\n")
    with pytest.raises(LinkConfigError, match="invalid TOML"):
        ZenohConfig.from_toml(path)
    path.write_text("[other]\n")
    with pytest.raises(LinkConfigError, match=r"no \[zenoh\]"):
        ZenohConfig.from_toml(path)


def test_cli_arguments() -> None:
    parser = argparse.ArgumentParser()
    ZenohConfig.add_arguments(parser)
    ns = parser.parse_args([])
    assert ZenohConfig.from_args(ns, ZenohConfig.listener(1234)) == ZenohConfig.listener(1234)
    ns = parser.parse_args(["--zenoh-connect", "tcp/127.0.0.1:5", "--zenoh-connect", "127.0.0.1:6"])
    cfg = ZenohConfig.from_args(ns, ZenohConfig.listener(1234))
    assert cfg.connect == ("tcp/127.0.0.1:5", "tcp/127.0.0.1:6") and cfg.listen == ()
    ns = parser.parse_args(["--zenoh-listen", "tcp/10.0.0.1:5"])
    with pytest.raises(LinkConfigError, match="loopback"):
        ZenohConfig.from_args(ns)


def test_free_port_is_loopback_and_bindable() -> None:
    port = free_tcp_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
    with pytest.raises(LinkConfigError):
        free_tcp_port("0.0.0.0")


def test_sessions_connect_and_close_twice() -> None:
    port = free_tcp_port()
    with (
        open_session(ZenohConfig.listener(port)) as a,
        open_session(ZenohConfig.connector(port)) as b,
    ):
        got: list[bytes] = []
        import threading

        event = threading.Event()

        def on_sample(sample) -> None:  # type: ignore[no-untyped-def]
            got.append(sample.payload.to_bytes())
            event.set()

        sub = b.declare_subscriber("rlsteer/test/ping", on_sample)
        pub = a.declare_publisher("rlsteer/test/ping")
        deadline_ok = False
        for _ in range(100):  # resend until the route exists; bounded
            pub.put(b"ping")
            if event.wait(0.1):
                deadline_ok = True
                break
        assert deadline_ok and got[0] == b"ping"
        sub.undeclare()
    a.close()
    b.close()  # closing again is safe


def test_listen_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ZenohSessionError, match=f"127.0.0.1:{port}"):
            open_session(ZenohConfig.listener(port))


def test_key_expressions() -> None:
    from bridge import keys

    assert keys.camera() == "rlsteer/ego/camera/jpeg"
    assert keys.camera("car-2") == "rlsteer/car-2/camera/jpeg"
    assert keys.telemetry("ego") == "rlsteer/ego/telemetry"
    for bad in ("", "a/b", "*", "ego$", "x" * 65, "with space"):
        with pytest.raises(LinkConfigError):
            keys.camera(bad)


def test_host_names_only_with_the_opt_in_and_only_well_formed() -> None:
    assert parse_endpoint("tcp/Simulator-PC:7447", allow_remote=True) == "tcp/simulator-pc:7447"
    assert parse_endpoint("sim.example.org:7447", allow_remote=True) == "tcp/sim.example.org:7447"
    for bad in ("tcp/bad_name:1", "tcp/-x:1", "tcp/x-:1", "tcp/1.2.3:5", "tcp/a..b:1"):
        with pytest.raises(LinkConfigError, match="neither an IP address nor a host name"):
            parse_endpoint(bad, allow_remote=True)


def test_names_are_resolved_when_the_session_opens(monkeypatch: pytest.MonkeyPatch) -> None:
    from bridge import zenoh_config

    check = zenoh_config.check_names_resolve
    check(ZenohConfig(listen=("tcp/localhost:7447",), allow_remote=True))  # resolves to loopback
    with pytest.raises(LinkConfigError, match="cannot resolve"):
        check(ZenohConfig(listen=("tcp/no-such-host.invalid:7447",), allow_remote=True))
    check(
        ZenohConfig(connect=("tcp/no-such-host.invalid:7447",), allow_remote=True)
    )  # zenoh retries a connect
    real = socket.getaddrinfo

    def wildcard(host: str, *a: object, **k: object) -> object:
        if host == "evil":
            return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", ("0.0.0.0", 7447))]
        return real(host, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(socket, "getaddrinfo", wildcard)
    with pytest.raises(LinkConfigError, match="wildcard"):
        check(ZenohConfig(connect=("tcp/evil:7447",), allow_remote=True))
    with pytest.raises(LinkConfigError, match="wildcard"):
        zenoh_config.open_session(ZenohConfig(listen=("tcp/evil:7447",), allow_remote=True))


def test_a_port_in_use_is_one_line_without_zenoh_source_paths() -> None:
    from bridge.errors import ZenohSessionError
    from bridge.zenoh_config import free_tcp_port, open_session

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session(ZenohConfig(listen=(endpoint,))), pytest.raises(ZenohSessionError) as info:
        open_session(ZenohConfig(listen=(endpoint,)))
    message = str(info.value)
    assert "Address already in use" in message and ".rs:" not in message and "\n" not in message
