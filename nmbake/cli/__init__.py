"""The ``nmbake`` command line: a click group whose commands chain.

Each command turns its flags into keyword options, and returns a :data:`~nmbake.pipeline.Step`;
the group runs the steps in order on one :class:`~nmbake.pipeline.Asset`. Core errors are
translated here, once: one line on stderr and the exit code the error carries.

Each command's module is imported only when that command runs (or ``--help`` lists it), and
commands import the heavy modules (numpy work, OpenImageIO, trimesh, numba) inside their steps,
so start-up stays fast.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import sys
import traceback
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import click

from nmbake import __version__

if TYPE_CHECKING:  # pragma: no cover - typing only
    from nmbake.errors import InputError

EXIT_OK, EXIT_VALIDATION, EXIT_USAGE, EXIT_FAILED = 0, 1, 2, 3


@dataclasses.dataclass
class Settings:
    """Global flags, kept on the click context for every command of a chain."""

    json: bool = False
    quiet: bool = False
    debug: bool = False
    stdout_taken: bool = False  # a step writes its output to standard output (``-o -``)

    @property
    def show_progress(self) -> bool:
        # Progress bars only for a person watching: never with --json/--quiet or into a pipe.
        return not (self.json or self.quiet or self.stdout_taken) and sys.stdout.isatty()


def settings() -> Settings:
    """The global :class:`Settings` of the running command."""
    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return Settings()
    root = ctx.find_root()
    obj = root.obj
    return obj if isinstance(obj, Settings) else Settings()


@contextlib.contextmanager
def progress(label: str, total: int) -> Iterator[Callable[[int], None] | None]:
    """A callback advancing a progress bar by n units, or None when no bar is shown."""
    if not settings().show_progress or total <= 1:
        yield None
        return
    with click.progressbar(length=total, label=label, file=sys.stderr) as bar:
        yield bar.update


def input_mesh(asset: Any, path: Any, command: str) -> tuple[Any, Any]:
    """The mesh a command works on: read from ``path``, else the chain's; and its name.

    With neither, the error is :func:`no_input`'s (the hint is :data:`CHAIN_IO`'s).
    """
    from nmbake.errors import InputError
    from nmbake.io.meshes import read_mesh

    if path is not None and str(path) == "-":
        from nmbake.io.files import stdin_file
        from nmbake.io.meshes import READ_FORMATS

        with stdin_file(READ_FORMATS, "a mesh") as tmp:
            try:
                mesh = read_mesh(tmp)
            except InputError as exc:
                raise InputError(str(exc).replace(str(tmp), "-")) from None
        return mesh, path
    if path is not None:
        return read_mesh(path), path
    if asset.mesh is not None:
        return asset.mesh, asset.mesh_path
    raise no_input(command, "mesh")


def optional_mesh(asset: Any, path: Any, *, from_chain: bool = True
                  ) -> tuple[Any, Any, dict[str, Any] | None]:
    """The mesh a command may also take (``validate --mesh``, ``preview --mesh``): read from
    ``path``, else the chain's when ``from_chain``, else None; its name and its read report
    (None when it was not read here)."""
    from nmbake.io.meshes import read_mesh, read_report

    if path is not None:
        mesh = read_mesh(path)
        return mesh, path, read_report(mesh)
    if from_chain and asset.mesh is not None:
        return asset.mesh, asset.mesh_path, None
    return None, None, None


def no_input(command: str, kind: str) -> InputError:
    """The error for ``command`` run with no ``kind`` (``"mesh"``, ``"map"``) to work on,
    worded as the chain's check words it, with :data:`CHAIN_IO`'s hint for the command."""
    from nmbake.errors import InputError
    from nmbake.pipeline import missing_input

    io = CHAIN_IO.get(command)
    return InputError(missing_input(command, kind, dict(io.hints if io else ()).get(kind)))


def say(message: str) -> None:
    """Print a human-readable line (to stdout; to stderr while an output goes to stdout),
    unless --quiet or --json."""
    s = settings()
    if not (s.quiet or s.json):
        click.echo(message, err=s.stdout_taken)


@dataclasses.dataclass(frozen=True)
class StepIO:
    """What a command takes from the chain, gives to it, and which of its parameters name files.

    ``needs`` maps a kind (``"mesh"``, ``"map"``) to the parameter that gives it instead of the
    chain (None: only the chain can). ``only_if`` makes a need or a make depend on a parameter
    being set (``preview --chain-mesh`` needs a mesh; ``height2normal --mesh`` makes one).
    """

    needs: tuple[tuple[str, str | None], ...] = ()
    makes: tuple[str, ...] = ()
    only_if: tuple[tuple[str, str], ...] = ()
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    hints: tuple[tuple[str, str], ...] = ()

    def step(self, run: Any, name: str, params: dict[str, Any]) -> Any:
        """``run`` as a :class:`~nmbake.pipeline.ChainStep` for these ``params``."""
        from pathlib import Path

        from nmbake.io.files import is_stdio
        from nmbake.pipeline import ChainStep

        cond = dict(self.only_if)

        def holds(kind: str) -> bool:
            return kind not in cond or bool(params.get(cond[kind]))

        def stdio(name: str, *, out: bool) -> bool:  # "-"; outputs also "FORMAT:-"
            value = params.get(name)
            return value is not None and (is_stdio(value) if out else str(value) == "-")

        def files(names: tuple[str, ...], *, out: bool) -> tuple[Path, ...]:
            return tuple(Path(params[n]) for n in names
                         if params.get(n) is not None and not stdio(n, out=out))

        needs = frozenset(k for k, arg in self.needs
                          if holds(k) and (arg is None or params.get(arg) is None))
        return ChainStep(run=run, name=name, needs=needs,
                         makes=frozenset(k for k in self.makes if holds(k)),
                         reads=files(self.reads, out=False),
                         writes=files(self.writes, out=True), hints=self.hints,
                         stdin=any(stdio(n, out=False) for n in self.reads),
                         stdout=any(stdio(n, out=True) for n in self.writes))


CHAIN_IO: dict[str, StepIO] = {
    "unwrap": StepIO(needs=(("mesh", "mesh"),), makes=("mesh",), reads=("mesh",),
                     writes=("output",), hints=(("mesh", "nmbake unwrap MESH"),)),
    "tangents": StepIO(needs=(("mesh", "mesh"),), makes=("mesh",), reads=("mesh",),
                       writes=("output",), hints=(("mesh", "nmbake tangents MESH"),)),
    "height2normal": StepIO(makes=("map", "mesh"), only_if=(("mesh", "mesh_path"),),
                            reads=("height", "mesh_path"), writes=("output",)),
    "bake": StepIO(needs=(("mesh", "low_path"),), makes=("map", "mesh"),
                   reads=("high_path", "low_path", "cage_path"),
                   writes=("output", "miss_mask"), hints=(("mesh", "--low LOW"),)),
    "validate": StepIO(needs=(("map", "normalmap"),),
                       reads=("normalmap", "mesh_path", "against"),
                       writes=("heatmap",), hints=(("map", "nmbake validate MAP.png"),)),
    "preview": StepIO(needs=(("map", "normalmap"), ("mesh", None)),
                      only_if=(("mesh", "chain_mesh"),),
                      reads=("normalmap", "albedo", "mesh_path"), writes=("output",),
                      hints=(("map", "nmbake preview MAP.png -o OUT.png"),
                             ("mesh", "--mesh FILE instead of --chain-mesh"))),
    "encode": StepIO(needs=(("map", "map_path"),), makes=("map",),
                     reads=("map_path", "roughness_path"),
                     writes=("output", "roughness_out"),
                     hints=(("map", "nmbake encode MAP -o OUT.dds"),)),
}
"""Each command's :class:`StepIO`; the chain is checked with these before its first step runs,
and :func:`no_input` words a step's missing input from their hints."""


class ChainCommand(click.Command):
    """A chained subcommand whose options may follow its arguments.

    click parses chained subcommands without interspersed options, so ``height2normal h.png
    -o n.png`` would fail. Here each subcommand takes the arguments up to the next word that
    names a command (and is not the value of an option), and parses those freely.
    """

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        group = ctx.parent.command if ctx.parent is not None else None
        names = set(group.list_commands(ctx)) if isinstance(group, click.Group) else set()
        valued = {
            opt
            for p in self.params
            if isinstance(p, click.Option) and not p.is_flag and not p.count
            for opt in (*p.opts, *p.secondary_opts)
        }
        slots = [p for p in self.params if isinstance(p, click.Argument)]
        cut, filled, skip = len(args), 0, False
        for i, token in enumerate(args):
            if skip or token.startswith("-"):
                skip = not skip and token in valued
                continue
            slot = slots[filled] if filled < len(slots) else None
            # A command's name ends this command, unless it is a value this argument takes
            # (``nmbake bench height2normal``).
            if token in names and not (
                isinstance(slot, click.Argument)
                and isinstance(slot.type, click.Choice)
                and token in slot.type.choices
            ):
                cut = i
                break
            filled += 1
        ctx.allow_interspersed_args = True
        super().parse_args(ctx, args[:cut])
        ctx.args = [*ctx.args, *args[cut:]]
        return ctx.args

    def invoke(self, ctx: click.Context) -> Any:
        """The command's step, told what it needs and makes (see :data:`CHAIN_IO`)."""
        run = super().invoke(ctx)
        io = CHAIN_IO.get(self.name or "")
        if io is None or not callable(run):
            return run
        return io.step(run, self.name or "step", ctx.params)


COMMAND_MODULES = {
    "bake": "nmbake.cli.bake",
    "batch": "nmbake.cli.batch",
    "bench": "nmbake.cli.bench",
    "encode": "nmbake.cli.encode",
    "height2normal": "nmbake.cli.height2normal",
    "preview": "nmbake.cli.preview",
    "tangents": "nmbake.cli.tangents",
    "unwrap": "nmbake.cli.unwrap",
    "validate": "nmbake.cli.validate",
}
"""The module of each command; importing it adds the command to the group. Importing them all
at start-up cost about 60 ms that a run of one command does not need."""


class ChainGroup(click.Group):
    """The chaining group, whose commands are imported when first looked up."""

    command_class = ChainCommand

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(self.commands) | set(COMMAND_MODULES))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in COMMAND_MODULES:
            from nmbake.processes import import_numpy_without_blas_threads

            import_numpy_without_blas_threads()  # before any command's module loads it
            importlib.import_module(COMMAND_MODULES[cmd_name])
        cmd = super().get_command(ctx, cmd_name)
        if cmd is not None:
            _files_checked_by_the_chain(cmd)
        return cmd


def _files_checked_by_the_chain(cmd: click.Command) -> None:
    """Let file parameters take folders, which the chain's check refuses in one line, exit 3.

    ``click.Path(dir_okay=False)`` answers a folder with exit 2 and a usage block, where a
    missing file gets one line and exit 3.
    """
    for param in cmd.params:
        if isinstance(param.type, click.Path) and param.type.file_okay:
            param.type.dir_okay = True


EPILOG = """\b
Examples:
  nmbake height2normal rock_h.png -o rock_n.png
  nmbake --json height2normal h.exr -o n.png --bits 16
  nmbake unwrap crate.obj tangents -o crate.glb
  cat rock_h.png | nmbake height2normal - -o - > rock_n.png
"""


@click.group(
    cls=ChainGroup,
    chain=True,
    epilog=EPILOG,
    context_settings={"help_option_names": ["-h", "--help"]},
)
@click.option("--json", "as_json", is_flag=True, help="Print a JSON report of every step.")
@click.option("--quiet", "-q", is_flag=True, help="Print nothing but errors.")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.version_option(__version__, prog_name="nmbake")
@click.pass_context
def cli(ctx: click.Context, as_json: bool, quiet: bool, debug: bool) -> None:
    """Bake tangent-space normal maps: height maps, MikkTSpace tangents, validation.

    Commands chain: a command given no input takes what the one before produced.
    """
    ctx.obj = Settings(json=as_json, quiet=quiet, debug=debug)


@cli.result_callback()
@click.pass_context
def run_steps(ctx: click.Context, steps: list[Any], **_: Any) -> None:
    from nmbake.pipeline import ChainError, run_chain

    s = settings()
    s.stdout_taken = any(getattr(step, "stdout", False) for step in steps)
    if s.stdout_taken and s.json:
        click.echo("nmbake: error: --json and -o - both write to standard output; drop one, "
                   "or write the output to a file", err=True)
        ctx.exit(EXIT_USAGE)
    if s.stdout_taken and sys.stdout is not None and sys.stdout.isatty():
        # A map's bytes on a terminal are noise and can leave it in a bad state (as gzip does).
        click.echo("nmbake: error: -o - writes binary to standard output, which is a terminal; "
                   "pipe or redirect it (-o - | ..., -o - > FILE), or give a file name", err=True)
        ctx.exit(EXIT_USAGE)
    try:
        asset = run_chain(list(steps))
    except ChainError as exc:
        if s.debug:
            traceback.print_exception(exc.cause)
        click.echo(f"nmbake: error: {exc}", err=True)
        if s.json:
            print_report(exc.asset, error=exc.to_dict())
        ctx.exit(exc.exit_code)
    if s.json:
        print_report(asset)
    if asset.failed_validation:
        ctx.exit(EXIT_VALIDATION)


def print_report(asset: Any, *, error: dict[str, Any] | None = None) -> None:
    """The ``--json`` report: every step's report, the files written and any ``error``."""
    from nmbake.pipeline import jsonable

    report: dict[str, Any] = {"version": __version__, "steps": jsonable(list(asset.reports)),
                              "written": jsonable(list(asset.written))}
    if error is not None:
        report["error"] = error
    click.echo(json.dumps(report, indent=2))


class Stopped(BaseException):
    """Raised in the main thread by SIGINT or SIGTERM.

    Not a KeyboardInterrupt, which click turns into "Aborted!" and exit 1 (the code of a
    failed validation): this one passes click by and exits 128 + the signal's number. It
    unwinds every open output, so their temporary files are removed.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop(signum: int, frame: Any) -> None:
    raise Stopped(signum)


def install_signal_handlers() -> None:
    """SIGINT and SIGTERM raise :class:`Stopped` (unless the caller ignores them)."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:  # nohup, background jobs: keep it
            signal.signal(sig, _stop)


def main() -> None:
    """Entry point of the ``nmbake`` script."""
    import signal

    install_signal_handlers()
    try:
        cli(prog_name="nmbake")
    except Stopped as stop:
        for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal ends it at once
            signal.signal(sig, signal.SIG_DFL)
        from nmbake.processes import signal_name

        name = signal_name(stop.signum)
        with contextlib.suppress(OSError, ValueError):
            click.echo(f"nmbake: stopped by {name}; the unfinished output was not written",
                       err=True)
        # A writer thread may still be busy with a file already removed: leave at once.
        _exit_without_teardown(128 + stop.signum)
    except SystemExit as exc:
        _exit_without_teardown(exc.code)


def _exit_without_teardown(code: int | str | None) -> None:
    """Exit at once, skipping the interpreter's teardown of every object.

    With numba's compiler loaded that teardown takes 0.13-0.15 s of a ``bake`` or ``tangents``
    run (measured: 0.015 s this way); with numpy and OpenImageIO alone about 0.025 s of a
    0.3 s ``height2normal`` (measured interleaved with nvcompress). It frees memory the OS
    reclaims anyway. What an ordinary
    exit guarantees is kept: the exit handlers run (multiprocessing, logging, ``weakref``
    finalizers such as temporary directories) and the standard streams are flushed; every
    output is closed and renamed into place before the command returns.
    """
    import atexit
    import os

    atexit._run_exitfuncs()
    if isinstance(code, str):  # sys.exit("message"): printed, status 1
        print(code, file=sys.stderr)
        code = 1
    for stream in (sys.stdout, sys.stderr):
        if stream is None:  # a closed standard stream (started with 1>&-)
            continue
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or broken pipe: nothing more can be written
            pass
    os._exit(code or 0)


def load_commands() -> None:
    """Import every command's module (for a process that will run many different commands)."""
    for module in COMMAND_MODULES.values():
        importlib.import_module(module)
