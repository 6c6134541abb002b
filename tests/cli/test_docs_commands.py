"""The commands the docs show are commands the program accepts, and they run.

Every ``dishsurf ...`` (or ``.venv/bin/dishsurf ...``) line of a fenced code block in
README.md and docs/*.md, with its ``\\`` continuation lines, is

1. parsed against the command line without running it: the command and subcommand
   exist, every option exists, every value converts and passes its checks, nothing
   required is missing (click's ``make_context``, resilient parsing off);
2. run, in a folder of its own per document (commands in document order, so that
   ``simulate epoch --out ref`` makes the ``ref`` a later ``targets ref e1`` reads;
   input files the docs take as given, such as ``scan.csv``, come from
   :func:`_inputs`). Those that finish in a few seconds run verbatim; the others run
   with the changes in :data:`FASTER` (``generic-small``, small counts), and those in
   :data:`NOT_RUN` are not run, each with its reason. Each must exit 0, or with the
   code its comment declares (``# exit 4: ...``: done, but look).

Commands in inline code (```dishsurf measure --out DIR```) are checked more loosely:
the command exists and every option it names exists.

``scripts/check-docs`` runs this file with ``DISHSURF_DOCS_VERBATIM=1``: every
command verbatim, :data:`NOT_RUN` included (minutes: qtt epochs, the demo).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import typer

from dishsurf.cli.main import app, main

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VERBATIM = os.environ.get("DISHSURF_DOCS_VERBATIM") == "1"
FAST_TELESCOPE = "generic-small"


@pytest.fixture(scope="module")
def small_epochs(epochs):
    """ref and e1 of generic-small (read-only): the session's ``epochs``."""
    return epochs


@dataclass(frozen=True)
class DocCommand:
    """One command shown in a document."""

    file: str  # relative to the repository
    line: int  # 1-based, of its first line
    text: str  # as shown, continuations joined
    args: tuple[str, ...]  # after "dishsurf"
    stdout_to: str | None = None  # "> FILE"

    @property
    def declared_exit(self):
        """The exit code its comment declares (``# ... exit 4 ...``), or 0."""
        m = re.search(r"#.*\bexits? (\d+)\b", self.text)
        return 0 if m is None else int(m[1])

    @property
    def where(self):
        return f"{self.file}:{self.line}"


_PROGRAM = ("dishsurf", ".venv/bin/dishsurf")


def _split(text):
    """(args after the program, stdout file) of one shell line, or None if not dishsurf."""
    if not text.split() or text.split()[0] not in _PROGRAM:
        return None
    try:
        tokens = shlex.split(text, comments=True)
    except ValueError as exc:  # an unclosed quote: fail where it is shown
        raise ValueError(f"{text!r}: {exc}") from None
    if not tokens or tokens[0] not in _PROGRAM:
        return None
    args, stdout_to = tokens[1:], None
    if ">" in args:
        i = args.index(">")
        args, stdout_to = args[:i], args[i + 1]
    return tuple(args), stdout_to


def code_block_commands(path):
    """Every dishsurf command in the fenced code blocks of a markdown file."""
    rel = path.relative_to(ROOT).as_posix()
    out, fenced, pending, start = [], False, "", 0
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            pending = ""
            continue
        if not fenced:
            continue
        if not pending:
            start = n
        # A comment may follow the continuation mark only in prose; shells need it last.
        body = line.rstrip()
        if body.endswith("\\"):
            pending += body[:-1] + " "
            continue
        text, pending = (pending + body).strip(), ""
        split = _split(text)
        if split is not None:
            out.append(DocCommand(rel, start, text, *split))
    return out


_INLINE = re.compile(r"`((?:\.venv/bin/)?dishsurf(?: [^`]*)?)`")


def inline_commands(path):
    """Every ``dishsurf ...`` in inline code outside the fenced blocks."""
    rel = path.relative_to(ROOT).as_posix()
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        for m in _INLINE.finditer(line):
            split = _split(m[1])
            if split is not None:
                out.append(DocCommand(rel, n, m[1], *split))
    return out


COMMANDS = [c for doc in DOCS for c in code_block_commands(doc)]
INLINE = [c for doc in DOCS for c in inline_commands(doc)]


def parse(args):
    """Parse ``dishsurf ARGS`` down to its command without running it.

    Returns the command's click context; raises click's usage errors (unknown command
    or option, a bad or missing value) and ``typer.Exit`` for ``--help``.
    """
    command = typer.main.get_command(app)
    ctx = command.make_context("dishsurf", list(args), resilient_parsing=False)
    while hasattr(command, "resolve_command"):
        rest = [*ctx._protected_args, *ctx.args]
        if not rest:  # a group that runs by itself (`dishsurf demo`)
            break
        name, command, rest = command.resolve_command(ctx, rest)
        ctx = command.make_context(name, rest, parent=ctx)
    return ctx


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c.where for c in COMMANDS])
def test_a_doc_command_parses(cmd, capsys):
    try:
        parse(cmd.args)
    except typer.Exit as done:  # --help
        assert done.exit_code == 0
    except Exception as exc:
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        pytest.fail(f"{cmd.where}: `{cmd.text}`: {message}", pytrace=False)


def _options_of(ctx):
    names = set()
    while ctx is not None:
        for p in ctx.command.params:
            names.update(getattr(p, "opts", ()))
            names.update(getattr(p, "secondary_opts", ()))
        ctx = ctx.parent
    return names


@pytest.mark.parametrize("cmd", INLINE, ids=[f"{c.where} {c.text}" for c in INLINE])
def test_an_inline_command_names_real_commands_and_options(cmd):
    command = typer.main.get_command(app)
    ctx = command.make_context("dishsurf", [], resilient_parsing=True)
    words = list(cmd.args)
    while hasattr(command, "resolve_command") and words and not words[0].startswith("-"):
        name = words.pop(0)
        sub = command.get_command(ctx, name)
        if sub is None:
            pytest.fail(f"{cmd.where}: `{cmd.text}`: no command {name!r}", pytrace=False)
        command = sub
        ctx = command.make_context(name, [], parent=ctx, resilient_parsing=True)
    known = _options_of(ctx) | {"--help"}
    for w in words:
        if w.startswith("-") and w.split("=")[0] not in known:
            pytest.fail(f"{cmd.where}: `{cmd.text}`: no option {w!r}", pytrace=False)


def test_the_docs_show_commands():
    files = {c.file for c in COMMANDS}
    assert {"README.md", "docs/design.md", "docs/measure.md", "docs/photogrammetry.md"} <= files
    assert len(COMMANDS) > 30 and len(INLINE) > 10


# --- running them ---------------------------------------------------------------------


def _telescope(name):
    return name if VERBATIM else FAST_TELESCOPE


def _replace_option(args, option, value, *, aliases=()):
    """``args`` with ``option VALUE`` set to ``value`` (added when absent)."""
    args = list(args)
    for opt in (option, *aliases):
        if opt in args:
            args[args.index(opt) + 1] = value
            return args
    return [*args, option, value]


def _small_telescope(args):
    return _replace_option(args, "--telescope", FAST_TELESCOPE, aliases=("-t",))


def _small_target_count(args):
    return [*_small_telescope(args), "--trials", "20", "--count", "16"]


def _small_pipeline_count(args):
    args = _small_telescope(args)
    for option, value in (("--draws", "1"), ("--trials", "1"), ("--exposures", "1")):
        args = _replace_option(args, option, value)
    return args


# Commands that take more than a few seconds, run faster here: (regex on the shown
# text, change, why). The changes keep every option the docs show.
FASTER = [
    (r"^(\.venv/bin/)?dishsurf simulate epoch ", _small_telescope, "qtt epochs take ~15 s each"),
    (r"^(\.venv/bin/)?dishsurf design coverage ", _small_telescope, "qtt coverage takes ~8 s"),
    (
        r"^(\.venv/bin/)?dishsurf design target-count",
        _small_target_count,
        "1000 trials x 12 counts x 4 variants with --plot take ~6 s",
    ),
    (
        r"^(\.venv/bin/)?dishsurf design pipeline-count",
        _small_pipeline_count,
        "the full-pipeline study simulates qtt epochs: 20 s to 1.5 min",
    ),
]
# Commands not run here at all: (regex on the shown text, why).
NOT_RUN = [
    (r"^(\.venv/bin/)?dishsurf demo\s*(#|$)", "two qtt epochs and a measurement: ~40 s"),
    (r"^dishsurf serve\b", "a service runs until stopped; test_service_serve.py starts one"),
    (r"--motion-prior fit", "fitting the motion prior takes ~15 s even on generic-small"),
    (r"--zernike-order cv", "cross-validating the order takes ~10 s even on generic-small"),
    (
        r"pipeline-count --rule rings,lines --draws 3",
        "1.5 min verbatim and ~10 s small; README.md's pipeline-count runs the study small",
    ),
]


def _plan(cmd):
    """(args to run, how they differ from the shown ones or None); None: not run."""
    if VERBATIM:
        return list(cmd.args), None
    for pattern, why in NOT_RUN:
        if re.search(pattern, cmd.text):
            return None, why
    for pattern, change, why in FASTER:
        if re.search(pattern, cmd.text):
            return change(cmd.args), why
    return list(cmd.args), None


def test_every_exception_is_used():
    texts = [c.text for c in COMMANDS]
    for pattern, *_ in FASTER + NOT_RUN:
        assert any(re.search(pattern, t) for t in texts), f"no doc command matches {pattern!r}"


def _cloud(n, focal_length, diameter, *, centre=(0.0, 0.0), seed=0):
    from dishsurf.simulate.points import paraboloid_cloud

    rng = np.random.default_rng(seed)
    return paraboloid_cloud(n, focal_length, diameter, error_m=0.2e-3, centre_m=centre, rng=rng)


def _inputs(folder, telescope, epochs):
    """The input files the docs take as given, for a telescope's epochs."""
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.telescope import load_telescope

    pts = _cloud(600, 8.75, 25.0).points_m
    np.savetxt(folder / "scan.csv", pts, delimiter=",", header="x,y,z", comments="")
    np.savetxt(folder / "scan-mm.csv", pts * 1e3, delimiter=",", header="x,y,z", comments="")
    # (A panel-sized patch, 8 m at r = 30 m, does not converge in fixed-focal: the
    # fit's matter, reported; a whole dish of that focal length here.)
    panel = _cloud(400, 36.3, 110.0, seed=1).points_m
    np.savetxt(folder / "panel.txt", panel)
    # One PTX scan, identity transform: cols, rows, position, axes, 4x4, points.
    head = ["600", "1", "0 0 0", "1 0 0", "0 1 0", "0 0 1"]
    head += ["1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
    body = [f"{x:.6f} {y:.6f} {z:.6f} 0.5" for x, y, z in pts]
    (folder / "scan.ptx").write_text("\n".join(head + body) + "\n")
    # A total station 40 m off the dish, angles in gon, zenith distances.
    rel = pts + np.array([0.0, 40.0, 5.0])
    s = np.linalg.norm(rel, axis=1)
    hz = np.degrees(np.arctan2(rel[:, 0], rel[:, 1])) % 360.0 / 0.9
    v = 100.0 - np.degrees(np.arcsin(rel[:, 2] / s)) / 0.9
    np.savetxt(
        folder / "ts.csv",
        np.column_stack([hz, v, s]),
        delimiter=",",
        header="Hz,V,SD",
        comments="",
        fmt="%.7f",
    )
    toml = (ROOT / "src/dishsurf/data/telescopes/generic-small.toml").read_text()
    (folder / "mydish.toml").write_text(
        toml.replace('name = "generic-small"', 'name = "mydish"', 1)
    )
    ids = actuator_ids(load_telescope(telescope).layout)
    (folder / "holo.csv").write_text(
        "# elevation_deg=50\nid,deviation_mm\n" + "".join(f"{i},0.01\n" for i in ids)
    )
    (folder / "now.csv").write_text("id,position_mm\n" + "".join(f"{i},0.0\n" for i in ids))
    # docs/service.md: a service's settings and those of an archive to restore into.
    for name in ("service", "restored"):
        (folder / f"{name}.toml").write_text(f'root = "{name}"\n')
    for name, path in epochs.items():
        shutil.copytree(path, folder / name)


@pytest.fixture(scope="module")
def doc_epochs(tmp_path_factory, request):
    """ref and e1 for the docs that measure them without making them."""
    if not VERBATIM:
        small = request.getfixturevalue("small_epochs")
        return FAST_TELESCOPE, {"ref": small / "ref", "e1": small / "e1"}
    root = tmp_path_factory.mktemp("qtt-epochs")
    common = ["simulate", "epoch", "--telescope", "qtt", "--elevation-deg", "50"]
    assert main([*common, "--reference", "--seed", "1", "--out", str(root / "ref")]) == 0
    deformed = ["--seed", "2", "--deformation", "normal:rms_mm=0.5,corr_m=15"]
    e1 = [*deformed, "--reference-dir", str(root / "ref"), "--out", str(root / "e1")]
    assert main([*common, *e1]) == 0
    return "qtt", {"ref": root / "ref", "e1": root / "e1"}


def _run(cmd, args, folder, capsys):
    """Run one command in ``folder``; (exit code, stderr, seconds)."""
    # The --units mm line reads the same name as the metre lines: its own copy, in mm.
    if "--units" in args and args[args.index("--units") + 1] == "mm" and "scan.csv" in args:
        args = [a if a != "scan.csv" else "scan-mm.csv" for a in args]
    for option in ("--plot",):
        if option in args:
            (folder / args[args.index(option) + 1]).parent.mkdir(parents=True, exist_ok=True)
    cwd = Path.cwd()
    os.chdir(folder)
    t0 = time.perf_counter()
    try:
        out = io.StringIO()
        with contextlib.redirect_stdout(out) if cmd.stdout_to else contextlib.nullcontext():
            code = main(args)
        if cmd.stdout_to:
            Path(cmd.stdout_to).write_text(out.getvalue())
    finally:
        os.chdir(cwd)
    _, err = capsys.readouterr()
    return code, err, time.perf_counter() - t0


DOC_FILES = sorted({c.file for c in COMMANDS})


@pytest.mark.parametrize("doc", DOC_FILES)
def test_the_commands_of_a_doc_run(doc, tmp_path, capsys, doc_epochs):
    cmds = [c for c in COMMANDS if c.file == doc]
    made = {
        c.args[c.args.index("--out") + 1]
        for c in cmds
        if c.args[:2] == ("simulate", "epoch") and "--out" in c.args
    }
    telescope, epochs = doc_epochs
    if made:
        epochs = {}  # the doc makes its own epochs (of the telescope it names)
        telescope = _telescope("qtt")
    _inputs(tmp_path, telescope, {k: v for k, v in epochs.items() if k not in made})
    failures, skipped, timings = [], [], []
    for cmd in cmds:
        args, why = _plan(cmd)
        if args is None:
            skipped.append(f"{cmd.where} not run: {why}")
            continue
        code, err, seconds = _run(cmd, args, tmp_path, capsys)
        # Printed, not asserted (a shared machine's load would make it flaky): a
        # command verbatim here above ~5 s belongs in FASTER.
        timings.append(f"{seconds:5.1f} s  {cmd.where}")
        # A command whose comment declares an exit code (`# exit 4: ...`) exits with it
        # verbatim; here, on generic-small's data, it may also exit 0.
        ok = {cmd.declared_exit} if VERBATIM else {0, cmd.declared_exit}
        if code not in ok:
            shown = "" if why is None else f" (run as `dishsurf {shlex.join(args)}`: {why})"
            failures.append(f"{cmd.where}: `{cmd.text}`{shown} exited {code}: {err.strip()}")
    print("\n".join(skipped + timings))
    assert not failures, "\n".join(failures)
