"""deploy/docker-compose.yml parses, and every command in it is a real `mrmap` subcommand whose
`--help` works and whose arguments that subcommand's parser accepts.

PyYAML is not a dependency: the file is written in a small YAML subset that `parse_subset`
below reads (block mappings and sequences, flow sequences of scalars, quoted and plain
scalars, `|` literal blocks, comments). When PyYAML is installed the two readings must agree.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mrmap.deploy.cli import SUBCOMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "deploy" / "docker-compose.yml"
DOCKERFILE = ROOT / "deploy" / "Dockerfile"


class SubsetError(ValueError):
    pass


def _scalar(text: str, where: str):
    text = text.strip()
    if text.startswith('"'):
        if not text.endswith('"') or len(text) < 2:
            raise SubsetError(f"{where}: unterminated string {text!r}")
        return json.loads(text)  # double-quoted YAML = JSON for the escapes used here
    if text.startswith("'"):
        if not text.endswith("'") or len(text) < 2:
            raise SubsetError(f"{where}: unterminated string {text!r}")
        return text[1:-1].replace("''", "'")
    if text.startswith("["):
        if not text.endswith("]"):
            raise SubsetError(f"{where}: unterminated flow sequence {text!r}")
        inner = text[1:-1].strip()
        items = re.findall(r'\s*("(?:[^"\\]|\\.)*"|\'(?:[^\']|\'\')*\'|[^,]+)\s*(?:,|$)', inner)
        return [_scalar(i, where) for i in items] if inner else []
    if text.startswith(("{", "&", "*", "!", "?", "|", ">")) and text != "{}":
        raise SubsetError(f"{where}: {text[0]!r} is outside the subset this file uses")
    if text == "{}":
        return {}
    if text in ("", "~", "null"):
        return None
    if text in ("true", "false"):
        return text == "true"
    if re.fullmatch(r"[-+]?\d+", text):
        return int(text)
    return text


def _strip_comment(line: str) -> str:
    quote = None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in "\"'":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def parse_subset(text: str):
    """Parse the YAML subset; SubsetError names the line."""
    raw = text.splitlines()
    lines = []  # (line number, indent, content) of meaningful lines; literal blocks kept raw
    i = 0
    while i < len(raw):
        content = _strip_comment(raw[i])
        if content.strip():
            if "\t" in raw[i][: len(raw[i]) - len(raw[i].lstrip())]:
                raise SubsetError(f"line {i + 1}: tab in indentation")
            indent = len(content) - len(content.lstrip())
            if content.endswith(": |"):
                block, j = [], i + 1
                while j < len(raw) and (not raw[j].strip()
                                        or len(raw[j]) - len(raw[j].lstrip()) > indent):
                    block.append(raw[j])
                    j += 1
                while block and not block[-1].strip():
                    block.pop()
                cut = min(len(b) - len(b.lstrip()) for b in block if b.strip())
                lines.append((i + 1, indent, content.strip()[:-1].rstrip(),
                              "\n".join(b[cut:] for b in block) + "\n"))
                i = j
                continue
            start = i
            # a flow sequence may continue over several lines until its closing bracket
            while content.count("[") > content.count("]") and i + 1 < len(raw):
                i += 1
                content += " " + _strip_comment(raw[i]).strip()
            if content.count("[") != content.count("]"):
                raise SubsetError(f"line {start + 1}: unterminated flow sequence")
            lines.append((start + 1, indent, content.strip(), None))
        i += 1
    value, end = _block(lines, 0, lines[0][1] if lines else 0)
    if end != len(lines):
        raise SubsetError(f"line {lines[end][0]}: unexpected indentation")
    return value


def _block(lines, pos, indent):
    is_seq = lines[pos][2].startswith("- ") or lines[pos][2] == "-"
    out = [] if is_seq else {}
    while pos < len(lines):
        number, ind, content, literal = lines[pos]
        where = f"line {number}"
        if ind < indent:
            break
        if ind > indent:
            raise SubsetError(f"{where}: unexpected indentation")
        if is_seq:
            if not content.startswith("-"):
                raise SubsetError(f"{where}: expected '- item' in a sequence")
            item = content[1:].strip()
            if re.match(r"^[^\"'\[]*:( |$)", item):
                raise SubsetError(f"{where}: mappings inside sequences are outside the subset")
            out.append(_scalar(item, where))
            pos += 1
            continue
        m = re.match(r'^("[^"]*"|[^:"\']+):(?: (.*))?$', content)
        if not m:
            raise SubsetError(f"{where}: expected 'key: value', got {content!r}")
        key = m.group(1).strip('"')
        if key in out:
            raise SubsetError(f"{where}: duplicate key {key!r}")
        if literal is not None:
            out[key], pos = literal, pos + 1
        elif m.group(2) is not None and m.group(2).strip():
            out[key], pos = _scalar(m.group(2), where), pos + 1
        elif pos + 1 < len(lines) and lines[pos + 1][1] > ind:
            out[key], pos = _block(lines, pos + 1, lines[pos + 1][1])
        else:
            out[key], pos = None, pos + 1
    return out, pos


# -- the parser itself ------------------------------------------------------------------------

def test_subset_parser_reads_what_it_claims():
    text = (
        "# top\n"
        "a:\n"
        "  b: \"x # not a comment\"  # a comment\n"
        "  c: [\"mrmap\", 'it''s',\n"
        "      plain, 7]  # continued\n"
        "  d:\n"
        "    - one\n"
        "    - \"two\"\n"
        "  e:\n"
        "  f: |\n"
        "    line 1\n"
        "      line 2\n"
        "  g: true\n"
    )
    assert parse_subset(text) == {"a": {
        "b": "x # not a comment", "c": ["mrmap", "it's", "plain", 7], "d": ["one", "two"],
        "e": None, "f": "line 1\n  line 2\n", "g": True}}


@pytest.mark.parametrize("bad", [
    "a:\n  b: 1\n   c: 2\n",  # bad indentation
    "a: {b: 1}\n",  # flow mapping
    "a: &x 1\n",  # anchor
    "a:\n  - b: 1\n",  # mapping in a sequence
    "a: 1\na: 2\n",  # duplicate key
    'a: "open\n',  # unterminated string
])
def test_subset_parser_refuses_what_it_does_not_read(bad):
    with pytest.raises(SubsetError):
        parse_subset(bad)


# -- the compose file -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def compose():
    return parse_subset(COMPOSE.read_text())


def test_pyyaml_agrees_when_installed(compose):
    yaml = pytest.importorskip("yaml")
    assert yaml.safe_load(COMPOSE.read_text()) == compose


def test_topology_fleet_router_center_and_three_robot_hosts(compose):
    services = compose["services"]
    assert {"fleet-router", "center"} <= set(services)
    for i in range(3):
        for part in ("router", "driver", "agent"):
            assert f"robot{i}-{part}" in services
        # a robot host = its router's network namespace, shared by its driver and agent
        for part in ("driver", "agent"):
            assert services[f"robot{i}-{part}"]["network_mode"] == f"service:robot{i}-router"
    assert services["center"]["network_mode"] == "service:fleet-router"
    networked = [n for n, s in services.items() if "networks" in s]
    assert sorted(networked) == sorted(["fleet-router", *(f"robot{i}-router" for i in range(3))])
    for name in networked:
        assert set(services[name]["networks"]) <= set(compose["networks"])
    # the map is written to a named volume
    volumes = services["center"]["volumes"]
    assert any(v.split(":")[0] in compose["volumes"] for v in volumes)
    assert "--out" in services["center"]["command"]


def _commands(compose):
    return {name: s["command"] for name, s in compose["services"].items()}


def test_every_command_is_an_mrmap_subcommand(compose):
    for name, command in _commands(compose).items():
        assert isinstance(command, list) and command[:1] == ["mrmap"], name
        assert command[1] in SUBCOMMANDS, f"{name}: {command[1]!r} is not an mrmap subcommand"


def test_every_subcommand_help_works_and_accepts_the_arguments(compose):
    subs = sorted({command[1] for command in _commands(compose).values()})
    failures = []
    for sub in subs:
        done = subprocess.run([sys.executable, "-m", "mrmap.deploy.cli", sub, "--help"], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            failures.append(f"mrmap {sub} --help: exit {done.returncode}: "
                            f"{done.stderr.strip()[-500:]}")
    assert not failures, "\n".join(failures)
    for name, command in _commands(compose).items():
        try:
            build_parser(load=command[1]).parse_args(command[1:])
        except SystemExit as exc:
            pytest.fail(f"service {name}: `{' '.join(command)}` is refused by its parser ({exc})")


def test_dockerfile_builds_the_package_and_provides_mrmap(compose):
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11", text, re.M)
    assert re.search(r"pip install .*\.", text)
    build = compose["services"]["fleet-router"]["build"]
    assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == DOCKERFILE
    images = {s.get("image") for s in compose["services"].values()}
    assert images == {"mrmap:latest"}


def test_initial_poses_agree_between_center_roster_agents_and_world(compose):
    import tomllib

    from mrmap.sim2d.world import load_world

    roster = tomllib.loads(compose["configs"]["center_toml"]["content"])["robots"]
    poses = {r["id"]: r["initial_pose"] for r in roster}
    specs = load_world("office_maze").default_robots(3, 0)
    assert poses == {s.robot_id: list(s.start_pose) for s in specs}
    for k, spec in enumerate(specs):
        command = compose["services"][f"robot{k}-agent"]["command"]
        assert command[command.index("--robot") + 1] == spec.robot_id
        given = [float(v) for v in command[command.index("--initial-pose") + 1].split(",")]
        assert given == pytest.approx(list(spec.start_pose))
