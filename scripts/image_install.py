"""The Dockerfile's installer: make the virtual environment /opt/vlacell and install one extra into it.

Run inside an image build (the ``venv-*`` stages), in two steps so that a change to the source reinstalls
only the project, not its few gigabytes of dependencies::

    image_install.py deps EXTRA      # the requirements of the core + EXTRA, read from a pyproject.toml
    image_install.py project EXTRA   # the project's wheel with EXTRA; its requirements are already there

``EXTRA`` is an optional-dependency group of ``pyproject.toml`` (``robot``, ``policy``...) or ``""`` for the
core only. The ``deps`` step reads the pyproject file given by ``--pyproject`` (the Dockerfile bind-mounts it,
so that step's layer changes only with that file), follows references to the project's own extras
(``vlacell[robot]``) and leaves environment markers to pip. The ``project`` step installs the wheel from
``--wheels`` (the directory holds exactly one ``vlacell-*.whl``) the ordinary way: pip finds what the ``deps``
step installed already satisfying it, so it installs just the wheel; if pyproject.toml and the wheel disagree,
pip installs whatever is missing instead of leaving a broken environment. Then ``vlacell --help`` must run.

Environment: ``PIP_CERT`` is set to the build secret ``/run/secrets/ca_bundle`` when that file is not empty
(a CA bundle for a TLS-intercepting proxy; compose's default secret is an empty file); ``TORCH_INDEX_URL``,
when set, is given to pip as an extra index (another CUDA build of torch).

Exit status: pip's or the check's when one fails, 2 for a usage error (an unknown extra, no single wheel).
Standard library only: it runs on the base image's bare Python.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tomllib
from collections.abc import Sequence
from pathlib import Path

VENV = Path("/opt/vlacell")
CA_SECRET = Path("/run/secrets/ca_bundle")
_SELF = re.compile(r"^\s*(?P<name>[A-Za-z0-9._-]+)\s*\[(?P<extras>[^\]]*)\]\s*$")


class UsageError(Exception):
    """An extra the project does not have, or not exactly one wheel."""


def normalise(name: str) -> str:
    """A distribution name as PEP 503 compares them (``Foo_Bar`` == ``foo-bar``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def requirements(pyproject: dict[str, object], extra: str) -> list[str]:
    """The core requirements plus those of ``extra`` (``""``: the core only), the project's references to
    its own extras (``vlacell[camera,robot]``) replaced by those extras' requirements, in order, once each.

    Raises :class:`UsageError` for an extra the project does not define."""
    project = pyproject["project"]
    assert isinstance(project, dict)
    name = normalise(str(project["name"]))
    groups: dict[str, list[str]] = project.get("optional-dependencies", {})
    out: list[str] = []
    seen: set[str] = set()

    def add(group: str) -> None:
        if group in seen:
            return
        seen.add(group)
        if group not in groups:
            raise UsageError(f"pyproject.toml has no optional-dependency group {group!r} ({sorted(groups)})")
        for requirement in groups[group]:
            match = _SELF.match(requirement)
            if match and normalise(match["name"]) == name:
                for inner in match["extras"].split(","):
                    add(inner.strip())
            elif requirement not in out:
                out.append(requirement)

    out.extend(r for r in project.get("dependencies", []) if r not in out)
    if extra:
        add(extra)
    return out


def pip_environment() -> dict[str, str]:
    """The environment for pip: PIP_CERT from the build secret when one was given."""
    env = dict(os.environ)
    if CA_SECRET.is_file() and CA_SECRET.stat().st_size > 0:
        env["PIP_CERT"] = str(CA_SECRET)
    return env


def pip(venv: Path, args: Sequence[str]) -> None:
    """``pip install`` into ``venv`` (made first when missing); raises CalledProcessError when pip fails."""
    if not (venv / "bin" / "pip").exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    index = os.environ.get("TORCH_INDEX_URL", "")
    extra_index = ["--extra-index-url", index] if index else []
    command = [str(venv / "bin" / "pip"), "install", *extra_index, *args]
    subprocess.run(command, check=True, env=pip_environment())


def the_wheel(wheels: Path) -> Path:
    found = sorted(wheels.glob("vlacell-*.whl"))
    if len(found) != 1:
        raise UsageError(f"expected one vlacell wheel in {wheels}, found {[p.name for p in found]}")
    return found[0]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="image_install.py", description=__doc__.splitlines()[0])
    parser.add_argument("step", choices=("deps", "project"))
    parser.add_argument("extra", help='an optional-dependency group, or "" for the core only')
    parser.add_argument("--pyproject", type=Path, default=Path("/tmp/vlacell/pyproject.toml"))
    parser.add_argument("--wheels", type=Path, default=Path("/wheels"))
    parser.add_argument("--venv", type=Path, default=VENV)
    args = parser.parse_args(argv)
    try:
        if args.step == "deps":
            wanted = requirements(tomllib.loads(args.pyproject.read_text()), args.extra)
            pip(args.venv, wanted)
        else:
            wheel = the_wheel(args.wheels)
            pip(args.venv, [f"{wheel}[{args.extra}]" if args.extra else str(wheel)])
            subprocess.run([str(args.venv / "bin" / "vlacell"), "--help"], check=True,
                           stdout=subprocess.DEVNULL)  # fmt: skip
    except UsageError as exc:
        sys.stderr.write(f"image_install.py: {exc}\n")
        return 2
    except subprocess.CalledProcessError as exc:
        sys.stderr.write(f"image_install.py: {' '.join(map(str, exc.cmd))} exited {exc.returncode}\n")
        return exc.returncode or 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
