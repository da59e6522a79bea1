"""docker-compose.yml: valid for a real compose parser, and its commands are the loop's commands."""

from __future__ import annotations

import argparse
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from bridge.can_bus import config_from_args
from bridge.converter_box import ConverterBoxConfig
from bridge.converter_box import build_parser as converter_parser
from bridge.zenoh_config import ZenohConfig
from simulator_pc.cli import build_parser as simulator_parser
from system_pc.loop import LoopConfig, commands
from system_pc.process import build_parser as system_parser

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = shutil.which("docker-compose")
pytestmark = pytest.mark.skipif(
    COMPOSE is None, reason="Debian's docker-compose is not installed (.ci/run installs it)"
)


def _config(*files: str) -> dict:
    args = [COMPOSE or "docker-compose"]
    for f in files:
        args += ["-f", str(ROOT / f)]
    out = subprocess.run(
        [*args, "config"], capture_output=True, text=True, cwd=ROOT, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    return yaml.safe_load(out.stdout)


PARSERS = {
    "converter-box": converter_parser,
    "simulator-pc": simulator_parser,
    "system-pc": system_parser,
}


@pytest.mark.parametrize(
    "files",
    [
        ("docker-compose.yml",),
        ("docker-compose.yml", "docker-compose.socketcan.yml"),
        ("docker-compose.yml", "docker-compose.v4l2.yml"),
    ],
)
def test_compose_files_parse_and_their_commands_parse_too(files: tuple[str, ...]) -> None:
    cfg = _config(*files)
    services = cfg["services"]
    assert {"converter-box", "simulator-pc", "system-pc"} <= set(services)
    for name, parser in PARSERS.items():
        command = services[name]["command"]
        assert command[0] == name  # the console script of the same name
        args = parser().parse_args(
            command[1:]
        )  # every flag docker compose passes exists (SystemExit otherwise)
        _links_accept(name, args, services[name].get("environment", {}))


def _links_accept(name: str, args: argparse.Namespace, environment: dict[str, str]) -> None:
    """The link configurations the service builds from its arguments are valid too (the
    network rule: names only with the opt-in, never a wildcard), as the processes build them."""
    if name == "converter-box":
        ConverterBoxConfig(host=args.host, port=args.port, allow_remote=args.allow_remote)
        return
    if name == "simulator-pc":
        ZenohConfig(listen=(args.zenoh_listen,), allow_remote=bool(args.zenoh_allow_remote))
    elif args.video == "zenoh":
        ZenohConfig(
            connect=tuple(args.zenoh_connect or ()), allow_remote=bool(args.zenoh_allow_remote)
        )
    config_from_args(args, env={k: str(v) for k, v in environment.items()})


def test_compose_runs_the_commands_rlsteer_loop_runs() -> None:
    services = _config("docker-compose.yml")["services"]
    loop = commands(LoopConfig(run_dir=Path("/data/recordings")), 7447, 54701, "rid")

    def flags(argv: list[str]) -> set[str]:
        return {a.split("=")[0] for a in argv if a.startswith("--")}

    for name in PARSERS:
        compose_cmd = services[name]["command"]
        loop_cmd = loop[name]
        assert Path(loop_cmd[0]).name == name or loop_cmd[:2] == [loop_cmd[0], "-m"]
        if name != "converter-box":
            assert compose_cmd[1] == "run" and "run" in loop_cmd
        # the compose service uses the loop's own options (endpoints differ: service names there)
        missing = (
            flags(compose_cmd)
            - flags(loop_cmd)
            - {"--zenoh-allow-remote", "--allow-remote", "--rerun-recording-id"}
        )
        assert not missing, f"{name}: compose passes options the loop never tests: {missing}"


def test_compose_shares_volumes_for_knowledge_and_recordings() -> None:
    cfg = _config("docker-compose.yml")
    assert {"knowledge", "recordings"} <= set(cfg["volumes"])
    sock = _config("docker-compose.yml", "docker-compose.socketcan.yml")["services"]
    assert sock["vcan"]["privileged"] is True
    assert all(sock[s]["network_mode"] == "host" for s in PARSERS)
    v4l2 = _config("docker-compose.yml", "docker-compose.v4l2.yml")["services"]
    assert any("/dev/video0" in d for d in v4l2["system-pc"]["devices"])


def test_the_image_compiles_every_kernel_module_at_build_time() -> None:
    # the Dockerfile's warm-up step imports the kernel modules so that a container starts without
    # compiling: it must name every module that holds a kernel, and only modules that exist
    import importlib.util
    import re

    text = (ROOT / "Dockerfile").read_text(encoding="utf-8")
    match = re.search(r'python -c "import ([^"]+)"', text)
    assert match is not None, "the Dockerfile has no warm-up import step"
    named = {m.strip() for m in match.group(1).split(",")}
    for module in sorted(named):
        assert importlib.util.find_spec(module) is not None, f"Dockerfile imports {module}"
    with_kernels = {
        ".".join(p.relative_to(ROOT).with_suffix("").parts)
        for package in ("common", "bridge", "simulator_pc", "system_pc")
        for p in (ROOT / package).rglob("*.py")
        if "@kernel(" in p.read_text(encoding="utf-8") and p.name != "jit.py"
    }
    assert with_kernels <= named, f"not compiled at build time: {sorted(with_kernels - named)}"
