"""CAN bus configuration (defaults < TOML < env < CLI), socketcan config path, opening buses."""

from __future__ import annotations

import argparse
import socket
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

import bridge.can_bus as can_bus
from bridge.can_bus import (
    DEFAULT_BITRATE,
    DEFAULT_CHANNEL,
    CanBusConfig,
    add_can_arguments,
    config_from_args,
    free_port,
    hub_url,
    open_bus,
)
from bridge.can_codec import VehicleState
from bridge.errors import CanBusError, LinkConfigError
from bridge.steering_link import (
    SteeringReceiver,
    SteeringSender,
    VehicleStateReceiver,
    VehicleStateSender,
)
from simulator_pc.eps import Eps


def write_toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "link.toml"
    path.write_text(text, encoding="utf-8")
    return path


def kernel_has_af_can() -> bool:
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False
    try:
        socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


# --------------------------------------------------------------------------- defaults, kwargs


def test_defaults_are_the_remote_hub_on_loopback() -> None:
    config = CanBusConfig()
    assert (config.interface, config.channel, config.bitrate) == (
        "remote",
        DEFAULT_CHANNEL,
        DEFAULT_BITRATE,
    )
    assert DEFAULT_CHANNEL == "ws://127.0.0.1:54701/"
    assert config.bus_kwargs() == {
        "interface": "remote",
        "channel": DEFAULT_CHANNEL,
        "bitrate": 500_000,
    }


def test_resolve_without_any_source_gives_defaults() -> None:
    assert CanBusConfig.resolve(env={}) == CanBusConfig()


def test_socketcan_config_path_gives_device_kwargs_without_bitrate() -> None:
    config = CanBusConfig(interface="socketcan", channel="vcan0", bitrate=250_000)
    # SocketCAN bit rates are set with `ip link`, so python-can gets no bitrate.
    assert config.bus_kwargs() == {"interface": "socketcan", "channel": "vcan0"}


def test_virtual_kwargs_do_not_echo_own_frames() -> None:
    assert CanBusConfig("virtual", "x").bus_kwargs() == {
        "interface": "virtual",
        "channel": "x",
        "receive_own_messages": False,
    }


# --------------------------------------------------------------------------- precedence


def test_precedence_defaults_toml_env_cli(tmp_path: Path) -> None:
    toml = write_toml(
        tmp_path, '[can]\ninterface = "socketcan"\nchannel = "vcan0"\nbitrate = 250000\n'
    )
    assert CanBusConfig.resolve(toml_path=toml, env={}) == CanBusConfig(
        "socketcan", "vcan0", 250_000
    )
    env = {"CAN_CHANNEL": "vcan1", "CAN_BITRATE": "125000"}
    assert CanBusConfig.resolve(toml_path=toml, env=env) == CanBusConfig(
        "socketcan", "vcan1", 125_000
    )
    got = CanBusConfig.resolve(toml_path=toml, env=env, channel="can2", bitrate=1_000_000)
    assert got == CanBusConfig("socketcan", "can2", 1_000_000)


def test_new_interface_brings_its_default_channel(tmp_path: Path) -> None:
    toml = write_toml(tmp_path, '[can]\ninterface = "socketcan"\nchannel = "vcan0"\n')
    assert (
        CanBusConfig.resolve(toml_path=toml, env={"CAN_INTERFACE": "virtual"}).channel == "rlsteer"
    )
    assert CanBusConfig.resolve(env={"CAN_INTERFACE": "socketcan"}).channel == "can0"
    got = CanBusConfig.resolve(
        env={"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "vcan3"}, interface="remote"
    )
    assert got.channel == DEFAULT_CHANNEL  # the CLI switched interface without a channel


def test_environment_variables_are_read_from_os_environ(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench-7")
    monkeypatch.delenv("CAN_BITRATE", raising=False)
    assert CanBusConfig.resolve() == CanBusConfig("virtual", "bench-7")


def test_empty_environment_values_are_unset() -> None:
    assert CanBusConfig.resolve(env={"CAN_INTERFACE": " ", "CAN_CHANNEL": ""}) == CanBusConfig()


def test_cli_flags_through_argparse(tmp_path: Path) -> None:
    toml = write_toml(tmp_path, '[can]\nchannel = "ws://127.0.0.1:6000/"\n')
    parser = argparse.ArgumentParser()
    add_can_arguments(parser)
    args = parser.parse_args(["--can-config", str(toml), "--can-bitrate", "250000"])
    assert config_from_args(args, env={}) == CanBusConfig("remote", "ws://127.0.0.1:6000/", 250_000)
    args = parser.parse_args(
        ["--can-config", str(toml), "--can-interface", "socketcan", "--can-channel", "vcan0"]
    )
    assert config_from_args(args, env={"CAN_CHANNEL": "ws://127.0.0.1:7000/"}) == CanBusConfig(
        "socketcan", "vcan0"
    )


@pytest.mark.parametrize(
    "url",
    [
        "ws://converter-box:54701/",
        "ws://localhost:54701/",
        "ws://10.1.2.3:54701/",
        "ws://[2001:db8::1]:54701/",
    ],
)
def test_a_hub_off_loopback_needs_the_opt_in(url: str, tmp_path: Path) -> None:
    """The network rule, as for zenoh: a host name or non-loopback hub only with allow_remote."""
    with pytest.raises(LinkConfigError, match=r"can\.channel \(hub URL\).*(loopback|allow_remote)"):
        CanBusConfig.resolve(env={"CAN_CHANNEL": url})
    # each layer can give the opt-in: the environment, a TOML file, the command line
    assert CanBusConfig.resolve(env={"CAN_CHANNEL": url, "CAN_ALLOW_REMOTE": "1"}).allow_remote
    toml = write_toml(tmp_path, f'[can]\nchannel = "{url}"\nallow_remote = true\n')
    assert CanBusConfig.resolve(toml_path=toml, env={}).channel == url
    parser = argparse.ArgumentParser()
    add_can_arguments(parser)
    args = parser.parse_args(["--can-channel", url, "--can-allow-remote"])
    assert config_from_args(args, env={}) == CanBusConfig("remote", url, allow_remote=True)


def test_a_wildcard_hub_is_refused_even_with_the_opt_in() -> None:
    for url in ("ws://0.0.0.0:54701/", "ws://[::]:54701/"):
        with pytest.raises(LinkConfigError, match="wildcard"):
            CanBusConfig.resolve(env={"CAN_CHANNEL": url, "CAN_ALLOW_REMOTE": "yes"})


def test_a_malformed_opt_in_names_its_layer() -> None:
    with pytest.raises(
        LinkConfigError, match=r"^environment: can\.allow_remote: must be true or false"
    ):
        CanBusConfig.resolve(env={"CAN_ALLOW_REMOTE": "maybe"})
    with pytest.raises(LinkConfigError, match=r"can\.allow_remote: must be true or false"):
        CanBusConfig.from_mapping({"allow_remote": 1})


def test_from_mapping_ignores_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    assert CanBusConfig.from_mapping({"channel": "ws://127.0.0.1:1234/"}).interface == "remote"


# --------------------------------------------------------------------------- bad configuration


@pytest.mark.parametrize(
    ("mapping", "field"),
    [
        ({"interface": "udp_multicast"}, "multicast"),
        ({"interface": "carrier-pigeon"}, "unknown interface"),
        ({"interface": 3}, "can.interface"),
        ({"channel": "127.0.0.1:54701"}, "hub URL"),
        ({"channel": "ws://127.0.0.1/"}, "hub URL"),
        ({"channel": "ws://127.0.0.1:99999/"}, "port"),
        ({"interface": "socketcan", "channel": "can0; rm -rf /"}, "network interface name"),
        (
            {"interface": "socketcan", "channel": "a-very-long-device-name"},
            "network interface name",
        ),
        ({"bitrate": "fast"}, "can.bitrate"),
        ({"bitrate": True}, "can.bitrate"),
        ({"bitrate": 5_000_000}, "can.bitrate"),
        ({"bitrat": 500_000}, "bitrat"),
    ],
)
def test_malformed_settings_name_the_field(mapping: dict[str, object], field: str) -> None:
    with pytest.raises(LinkConfigError, match=field):
        CanBusConfig.from_mapping(mapping, source="test.toml")


def test_bad_bitrate_in_environment_is_a_clear_error() -> None:
    with pytest.raises(LinkConfigError, match="can.bitrate"):
        CanBusConfig.resolve(env={"CAN_BITRATE": "500k"})


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[can\ninterface=", "not valid TOML"),
        ("can = 3\n", "must be a table"),
        ('[can]\nspeed = "fast"\n', "can: unknown field 'speed'"),
    ],
)
def test_malformed_toml_files(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(LinkConfigError, match=message):
        CanBusConfig.from_toml(write_toml(tmp_path, text))


def test_missing_toml_file(tmp_path: Path) -> None:
    with pytest.raises(LinkConfigError, match="cannot read"):
        CanBusConfig.from_toml(tmp_path / "nope.toml")


def test_toml_without_can_table_gives_defaults(tmp_path: Path) -> None:
    assert CanBusConfig.from_toml(write_toml(tmp_path, "[other]\nx = 1\n")) == CanBusConfig()


# --------------------------------------------------------------------------- opening


def test_socketcan_open_fails_with_a_clear_error() -> None:
    config = CanBusConfig.resolve(
        env={"CAN_INTERFACE": "socketcan", "CAN_CHANNEL": "rlsteernodev0"}
    )
    with pytest.raises(CanBusError, match="socketcan rlsteernodev0") as info:
        open_bus(config)
    if not kernel_has_af_can():
        assert "AF_CAN" in str(info.value)


def test_remote_without_hub_fails_with_a_clear_error() -> None:
    config = CanBusConfig("remote", hub_url(free_port()))
    with pytest.raises(CanBusError, match="no CAN hub"):
        open_bus(config)


@pytest.fixture
def silent_server() -> Iterator[int]:
    """A TCP port that accepts connections and never answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)
    accepted: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                accepted.append(server.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1]
    finally:
        stop.set()
        thread.join()
        for conn in accepted:
            conn.close()
        server.close()


def test_remote_open_is_bounded_when_the_server_never_answers(
    silent_server: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(can_bus, "CONNECT_TIMEOUT_S", 0.3)
    with pytest.raises(CanBusError, match="did not answer"):
        open_bus(CanBusConfig("remote", hub_url(silent_server)))


def test_free_port_is_bindable() -> None:
    port = free_port()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


# --------------------------------------------------------------------------- virtual, in-process


def test_virtual_interface_carries_the_steering_link_in_process() -> None:
    config = CanBusConfig("virtual", f"test-{uuid.uuid4().hex}")
    eps = Eps(0.5, 100.0, watchdog_s=5.0)
    with SteeringSender.open(config) as tx, SteeringReceiver.open(config, eps) as rx:
        assert isinstance(tx.bus, can.BusABC)
        for seq in range(20):
            tx.send(seq % 11, seq)
        accepted = 0
        for _ in range(100):
            accepted += rx.poll(0.5)
            if accepted == 20:
                break
        assert accepted == 20
        assert eps.last_frame_seq == 19 and eps.stats.rejected_total == 0


def test_virtual_interface_carries_vehicle_states() -> None:
    config = CanBusConfig("virtual", f"test-{uuid.uuid4().hex}")
    with VehicleStateSender.open(config) as tx, VehicleStateReceiver.open(config) as rx:
        tx.send(VehicleState(speed_mps=8.0, steer_angle_rad=0.1, frame_seq=3, episode_reset=True))
        tx.send_status()
        states = []
        for _ in range(10):
            states += rx.poll(0.5)
            if states and rx.peer_status is not None:
                break
        assert [s.frame_seq for s in states] == [3]
        assert states[0].episode_reset and states[0].speed_mps == pytest.approx(8.0)
        assert rx.peer_status is not None


# ---------------------------------------------------------------- malformed files, through the CLIs


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xbd\xff\x00\x01" * 8, "cannot read CAN config: not UTF-8 text"),
        (b'[can]\nchannel = "ws://[::1:5/"\n', "can.channel: 'ws://[::1:5/' is not a valid URL"),
        (b'[can]\nchannel = "ws://127.0.0.1:99999/"\n', "can.channel: bad port in hub URL"),
        (
            b'[can]\ninterface = "socketcan"\nchannel = "can0; rm -rf /"\n',
            "can.channel: 'can0; rm -rf /' is not a network interface name",
        ),
        (b'[can]\ninterface = "pcan"\n', "can.channel: interface 'pcan' needs a channel"),
        (b"[can]\ninterface = 3\n", "can.interface: must be a non-empty string, got 3"),
        (b'[can]\nbitrate = "fast"\n', "can.bitrate: must be an integer"),
        (b"[can]\nbitrate = 5000000\n", "can.bitrate: 5000000 bit/s outside"),
        (b"can = 3\n", "[can] must be a table, got 3"),
        (b"[can\n", "not valid TOML"),
    ],
)
@pytest.mark.parametrize("cli", ["simulator-pc", "system-pc"])
def test_cli_names_the_can_config_file_and_field(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    content: bytes,
    message: str,
    cli: str,
) -> None:
    from simulator_pc.cli import main as simulator_main
    from system_pc.cli import main as system_main

    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE"):
        monkeypatch.delenv(name, raising=False)
    path = tmp_path / "can.toml"
    path.write_bytes(content)
    if cli == "simulator-pc":
        code = simulator_main(["run", "--can-config", str(path)])
    else:
        code = system_main(["run", "--video", "file:///nonexistent", "--can-config", str(path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"{path}: {message}" in lines[0]


def test_errors_name_the_layer_the_value_came_from(tmp_path: Path) -> None:
    good = write_toml(tmp_path, '[can]\ninterface = "virtual"\nchannel = "x"\n')
    with pytest.raises(LinkConfigError, match=r"^environment: can\.bitrate"):
        CanBusConfig.resolve(toml_path=good, env={"CAN_BITRATE": "500k"})
    with pytest.raises(
        LinkConfigError, match=r"^command line: can\.channel: 'ws://\[::1:5/' is not a valid URL"
    ):
        CanBusConfig.resolve(toml_path=good, env={}, interface="remote", channel="ws://[::1:5/")
    # the file's channel is replaced by the default of the interface the command line chose
    assert (
        CanBusConfig.resolve(toml_path=good, env={}, interface="remote").channel == DEFAULT_CHANNEL
    )
