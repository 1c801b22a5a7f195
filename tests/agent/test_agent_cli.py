"""Settings from the command line, the environment and a TOML file; the command's help
and its one-line refusals."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from agent_support import EXTHDR, ROOT, child_env
from pydantic import ValidationError

from ap_agent.cli import EXIT_FAILURE, EXIT_USAGE, build_parser, main
from ap_agent.frames import FrameSelection
from ap_agent.settings import AgentSettings, SettingsFileError, load_settings

RSSI_AGENT = ROOT / ".venv" / "bin" / "rssi-agent"
SOURCE = f"pcap:{EXTHDR}"
CONNECT = "tcp/127.0.0.1:9"


@pytest.fixture(autouse=True)
def clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in list(os.environ):
        if name.startswith("RSSI_AGENT_"):
            monkeypatch.delenv(name)


def write_toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "agent.toml"
    path.write_text(text)
    return path


def test_defaults() -> None:
    s = load_settings({"ap_id": "L-0003", "source": SOURCE, "connect": [CONNECT]})
    assert s.batch_period == 0.1
    assert s.frames is FrameSelection.PROBE
    assert s.mode == "client"
    assert s.speed == 1.0
    assert s.retime is False
    assert s.listen == []
    assert s.prefix == "rssi"


def test_command_line_over_environment_over_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = write_toml(
        tmp_path,
        f'ap_id = "FROM-FILE"\nsource = "{SOURCE}"\nconnect = ["{CONNECT}"]\n'
        "batch_period = 0.5\nmax_batch = 10\nspeed = 3.0\n",
    )
    monkeypatch.setenv("RSSI_AGENT_BATCH_PERIOD", "0.25")
    monkeypatch.setenv("RSSI_AGENT_MAX_BATCH", "20")
    s = load_settings({"max_batch": "30"}, config)
    assert s.ap_id == "FROM-FILE"  # only the file has it
    assert s.speed == 3.0  # only the file has it
    assert s.batch_period == 0.25  # environment over file
    assert s.max_batch == 30  # command line over both


def test_lists_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RSSI_AGENT_AP_ID", "A")
    monkeypatch.setenv("RSSI_AGENT_SOURCE", SOURCE)
    monkeypatch.setenv("RSSI_AGENT_CONNECT", "tcp/10.0.0.1:7447, tcp/10.0.0.2:7447")
    assert load_settings().connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    monkeypatch.setenv("RSSI_AGENT_CONNECT", '["tcp/10.0.0.3:7447"]')
    assert load_settings().connect == ["tcp/10.0.0.3:7447"]


def test_file_problems_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(SettingsFileError, match="unknown settings batch_perod"):
        load_settings({}, write_toml(tmp_path, "batch_perod = 1.0\n"))
    with pytest.raises(SettingsFileError, match="not valid TOML"):
        load_settings({}, write_toml(tmp_path, "ap_id = \n"))
    with pytest.raises(SettingsFileError, match="cannot read"):
        load_settings({}, tmp_path / "missing.toml")


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"ap_id": "a/b"}, "ap_id"),
        ({"batch_period": 0}, "batch_period"),
        ({"speed": -1}, "speed"),
        ({"source": "tape:x"}, "unknown source kind"),
        ({"connect": []}, "client mode needs a connect endpoint"),
        ({"retry_initial": 5, "retry_max": 1}, "retry_max"),
        ({"frames": "beacons"}, "frames"),
    ],
)
def test_bad_values_are_refused(values: dict[str, object], match: str) -> None:
    base: dict[str, object] = {"ap_id": "A", "source": SOURCE, "connect": [CONNECT]}
    with pytest.raises(ValidationError, match=match):
        load_settings(base | values)


def test_peer_mode_needs_no_connect_endpoint() -> None:
    assert load_settings({"ap_id": "A", "source": SOURCE, "mode": "peer"}).connect == []


def test_every_setting_has_a_flag() -> None:
    flags = {a.dest for a in build_parser()._actions}
    assert set(AgentSettings.model_fields) <= flags


def test_help_lists_flags_sources_and_environment() -> None:
    done = subprocess.run(
        [str(RSSI_AGENT), "--help"], capture_output=True, text=True, env=child_env(), check=False
    )
    assert done.returncode == 0
    for text in ("--ap-id", "--source", "--connect", "--batch-period", "--max-batch"):
        assert text in done.stdout
    for text in ("--frames", "--speed", "--retime", "--probe-command", "--config"):
        assert text in done.stdout
    assert "pcap:FILE" in done.stdout
    assert "live:IFACE" in done.stdout
    assert "RSSI_AGENT_BATCH_PERIOD" in done.stdout


@pytest.mark.parametrize(
    ("args", "status", "message"),
    [
        (["--source", SOURCE, "--connect", CONNECT], EXIT_USAGE, "ap_id is required"),
        (["--ap-id", "A", "--connect", CONNECT], EXIT_USAGE, "source is required"),
        (["--ap-id", "A", "--source", SOURCE], EXIT_USAGE, "needs a connect endpoint"),
        (["--bogus"], EXIT_USAGE, "unrecognized arguments: --bogus"),
        (["--ap-id", "A", "--source", SOURCE, "--speed", "fast"], EXIT_USAGE, "speed"),
        (["--ap-id", "A", "--source", SOURCE, "--frames", "x"], EXIT_USAGE, "--frames"),
        (
            ["--ap-id", "A", "--source", "pcap:/no/such.pcap", "--connect", CONNECT],
            EXIT_FAILURE,
            "cannot read /no/such.pcap",
        ),
        (
            ["--ap-id", "A", "--source", f"pcap:{ROOT / 'README.md'}", "--connect", CONNECT],
            EXIT_FAILURE,
            "is not a pcap or pcapng file",
        ),
        (
            ["--ap-id", "A", "--source", SOURCE, "--connect", "nonsense"],
            EXIT_USAGE,
            "zenoh configuration: Endpoints must be of the form",
        ),
        (
            ["--ap-id", "A", "--source", SOURCE, "--connect", CONNECT, "--probe-command", "nx-1"],
            EXIT_USAGE,
            "probe command 'nx-1' not found",
        ),
    ],
)
def test_refusals_are_one_line_with_a_status(
    args: list[str], status: int, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        raise SystemExit(main(args))
    assert exited.value.code == status
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith("rssi-agent: error: ")
    assert message in err


def test_the_entry_point_refuses_an_unreadable_source_in_one_line() -> None:
    done = subprocess.run(
        [str(RSSI_AGENT), "--ap-id", "A", "--source", "pcap:/no/such", "--connect", CONNECT],
        capture_output=True,
        text=True,
        env=child_env(),
        check=False,
    )
    assert done.returncode == EXIT_FAILURE
    assert done.stderr == "rssi-agent: error: cannot read /no/such: No such file or directory\n"
