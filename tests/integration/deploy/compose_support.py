"""Reading ``docker/``: compose files as compose reads them, and Dockerfiles.

No Docker engine runs in the tests, so this does the little of compose's work the checks
need: ``${VAR}`` interpolation (with ``:-`` defaults and ``:?`` required variables), YAML
merge keys (PyYAML's safe loader resolves ``<<: *anchor``), several ``-f`` files, and a
service's environment, command and bind mounts; and for a Dockerfile its instructions
with line continuations joined.
"""

from __future__ import annotations

import json
import re
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[3]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
SECOND_ROAD = DOCKER / "compose.second-road.yaml"

TEST_VARIABLES = {
    "CENTRE_WRITE_TOKEN": "compose-write-token",
    "CENTRE_READ_TOKEN": "compose-read-token",
}
"""Values of the variables the compose files require (``${NAME:?...}``)."""

_VARIABLE = re.compile(
    r"\$(?:\$|\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?:(?P<op>:?[-?+])(?P<arg>[^}]*))?\})"
)


class InterpolationError(ValueError):
    """A required variable is unset (compose refuses to start), or a bad ``$`` form."""


def variables(text: str) -> set[str]:
    """The names of every ``${NAME...}`` in ``text``."""
    return {m.group("name") for m in _VARIABLE.finditer(text) if m.group("name")}


def interpolate(value: str, env: Mapping[str, str]) -> str:
    """``value`` with ``$$``, ``${NAME}``, ``${NAME:-default}``, ``${NAME-default}``,
    ``${NAME:?message}``, ``${NAME?message}`` and ``${NAME:+other}`` replaced as compose does."""

    def replace(match: re.Match[str]) -> str:
        name = match.group("name")
        if name is None:
            return "$"
        op, arg = match.group("op"), match.group("arg") or ""
        current = env.get(name)
        unset_or_empty = not current
        if op is None:
            return current or ""
        if op in (":-", "-"):
            return arg if (unset_or_empty if op == ":-" else current is None) else str(current)
        if op in (":?", "?"):
            if unset_or_empty if op == ":?" else current is None:
                raise InterpolationError(f"{name}: {arg or 'required'}")
            return str(current)
        if op == ":+":
            return "" if unset_or_empty else arg
        return "" if current is None else arg

    rest = _VARIABLE.sub(replace, value)
    if "$" in _VARIABLE.sub("", value):
        raise InterpolationError(f"a '$' that is not $$ or ${{NAME...}} in {value!r}")
    return rest


def _interpolate_tree(node: Any, env: Mapping[str, str]) -> Any:
    if isinstance(node, str):
        return interpolate(node, env)
    if isinstance(node, list):
        return [_interpolate_tree(v, env) for v in node]
    if isinstance(node, dict):
        return {k: _interpolate_tree(v, env) for k, v in node.items()}
    return node


@dataclass
class Service:
    name: str
    spec: dict[str, Any]
    file: Path

    @property
    def environment(self) -> dict[str, str]:
        raw = self.spec.get("environment") or {}
        if isinstance(raw, list):
            pairs = [str(item).partition("=") for item in raw]
            return {key: value for key, _sep, value in pairs}
        return {str(k): v for k, v in raw.items()}

    @staticmethod
    def _words(value: Any) -> list[str]:
        if value is None:
            return []
        if isinstance(value, str):
            return shlex.split(value)
        return [str(v) for v in value]

    @property
    def command(self) -> list[str]:
        return self._words(self.spec.get("command"))

    @property
    def entrypoint(self) -> list[str] | None:
        value = self.spec.get("entrypoint")
        return None if value is None else self._words(value)

    @property
    def dockerfile(self) -> Path | None:
        """The Dockerfile the service is built from (None: a published image)."""
        build = self.spec.get("build")
        if build is None:
            return None
        if isinstance(build, str):
            return (self.file.parent / build / "Dockerfile").resolve()
        context = (self.file.parent / str(build.get("context", "."))).resolve()
        return (context / str(build.get("dockerfile", "Dockerfile"))).resolve()

    @property
    def build_context(self) -> Path | None:
        build = self.spec.get("build")
        if build is None:
            return None
        context = build if isinstance(build, str) else build.get("context", ".")
        return (self.file.parent / context).resolve()

    def bind_mounts(self) -> dict[PurePosixPath, Path]:
        """Container path → host path of the service's bind mounts (short syntax)."""
        mounts = {}
        for volume in self.spec.get("volumes") or []:
            source, _sep, rest = str(volume).partition(":")
            target = rest.split(":")[0]
            if source.startswith((".", "/")):
                mounts[PurePosixPath(target)] = (self.file.parent / source).resolve()
        return mounts

    def host_path(self, container_path: str) -> Path | None:
        """Where a file the service sees at ``container_path`` is on this machine."""
        path = PurePosixPath(container_path)
        for target, source in self.bind_mounts().items():
            if path == target:
                return source
            if target in path.parents:
                return source / path.relative_to(target)
        return None


@dataclass
class Compose:
    files: tuple[Path, ...]
    services: dict[str, Service]
    top: dict[str, Any] = field(default_factory=dict)


def load_compose(*files: Path, env: Mapping[str, str] | None = None) -> Compose:
    """The files merged the way ``docker compose -f A -f B`` merges them (here: later files
    only add services), interpolated with ``env`` (default: :data:`TEST_VARIABLES`)."""
    values = dict(TEST_VARIABLES if env is None else env)
    services: dict[str, Service] = {}
    top: dict[str, Any] = {}
    for path in files:
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
        document = _interpolate_tree(document, values)
        for name, spec in (document.get("services") or {}).items():
            assert name not in services, f"{path.name} redefines service {name}"
            services[name] = Service(name, spec, path)
        for key, value in document.items():
            if key != "services" and not key.startswith("x-"):
                top.setdefault(key, value)
    return Compose(tuple(files), services, top)


# -- Dockerfiles ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Instruction:
    keyword: str
    arguments: str

    def exec_form(self) -> list[str]:
        """The JSON array of ``ENTRYPOINT ["a", "b"]`` (or after ``HEALTHCHECK ... CMD``)."""
        text = self.arguments
        if self.keyword == "HEALTHCHECK":
            text = text.split(" CMD ", 1)[1]
        parsed = json.loads(text)
        assert isinstance(parsed, list), self
        return [str(p) for p in parsed]


def dockerfile_instructions(path: Path) -> list[Instruction]:
    """The instructions of a Dockerfile, continuation lines joined, comments dropped."""
    instructions = []
    pending = ""
    for line in path.read_text(encoding="utf-8").splitlines():
        stripped = line.strip()
        if not pending and (not stripped or stripped.startswith("#")):
            continue
        if stripped.endswith("\\"):
            pending += stripped[:-1] + " "
            continue
        whole = (pending + stripped).strip()
        pending = ""
        keyword, _sep, arguments = whole.partition(" ")
        instructions.append(Instruction(keyword.upper(), " ".join(arguments.split())))
    assert not pending, f"{path}: a continuation line at the end"
    return instructions


def env_pairs(instruction: Instruction) -> dict[str, str]:
    """``ENV A=1 B=2`` → ``{"A": "1", "B": "2"}``."""
    pairs = {}
    for word in shlex.split(instruction.arguments):
        key, sep, value = word.partition("=")
        assert sep, f"ENV in the legacy 'ENV KEY VALUE' form: {instruction}"
        pairs[key] = value
    return pairs


def ignore_patterns(dockerfile: Path) -> list[str]:
    """The patterns of ``<Dockerfile>.dockerignore`` beside it (BuildKit), if any."""
    path = dockerfile.with_name(dockerfile.name + ".dockerignore")
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]
