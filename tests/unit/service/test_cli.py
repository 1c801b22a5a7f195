"""The command line: refusing to listen unguarded, the openapi.yaml generator and checker."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from service.app import openapi_document, openapi_yaml
from service.cli import main


def test_serve_refuses_a_public_address_without_tokens(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("RSSI_WRITE_TOKENS", raising=False)
    monkeypatch.delenv("RSSI_READ_TOKENS", raising=False)
    assert main(["serve", "--host", "0.0.0.0", "--port", "1"]) == 2
    err = capsys.readouterr().err
    assert "refusing to listen on '0.0.0.0' without API tokens" in err


def test_invalid_flags_are_reported(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--port", "many"]) == 2
    assert "invalid setting port" in capsys.readouterr().err


def test_openapi_writes_checks_and_never_rewrites_on_check(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "openapi.yaml"
    assert main(["openapi", "--check", "-o", str(target)]) == 1
    assert not target.exists()
    assert main(["openapi", "-o", str(target)]) == 0
    assert target.read_text(encoding="utf-8") == openapi_yaml()
    assert main(["openapi", "--check", "-o", str(target)]) == 0
    target.write_text(target.read_text(encoding="utf-8").replace("list_roads", "roads"))
    stale = target.read_text(encoding="utf-8")
    capsys.readouterr()
    assert main(["openapi", "--check", "-o", str(target)]) == 1
    assert "-      operationId: roads" in capsys.readouterr().err
    assert target.read_text(encoding="utf-8") == stale


def test_openapi_to_stdout_is_the_document(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["openapi", "-o", "-"]) == 0
    assert yaml.safe_load(capsys.readouterr().out) == openapi_document()


def test_no_command_prints_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "serve" in capsys.readouterr().err


def test_evaluate_hands_its_arguments_to_the_evaluation(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["evaluate", "--help"])
    assert exited.value.code == 0
    assert "rssi-centre evaluate" in capsys.readouterr().out
