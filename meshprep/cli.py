"""The ``meshprep`` command line, on top of everything: each stage command is generated
from its record in :mod:`meshprep.pipelines.stages` (arguments, options, help, defaults and
bounds), parses its arguments, runs the stage (:func:`meshprep.pipelines.command.run_command`),
and writes its outputs and a report; ``run`` and ``demo`` compose the stages.

Exit status: 0 success, 2 bad input (one line on stderr), 1 internal failure.
"""

import json
import os
import sys
import traceback

import click

from meshprep import __version__
from meshprep.infra.atomic import write_text
from meshprep.infra.errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


def _write_report(path, report):
    """The JSON report to ``path`` (atomically), or to standard output for ``-``."""
    if not path:
        return
    text = json.dumps(report, indent=2, default=str) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        write_text(path, text)


def _say(line, report=None):
    """The command's one-line summary: on standard output, unless the JSON report goes there
    (``--report -``: then on standard error) or ``--quiet`` was given."""
    if _STATE["quiet"] or not line:
        return
    click.echo(line, err=str(report) == "-")


def _bars():
    from meshprep.infra.progress import Bars, Silent

    return Silent() if _STATE["quiet"] else Bars()


#: the group's -q/-v, for the commands it runs
_STATE = {"quiet": False}


def _report_option():
    return click.Option(["report", "--report"], type=click.Path(dir_okay=False, allow_dash=True),
                        help="Write the JSON report here (- for standard output).")


def _configure_logging(verbose, quiet):
    """meshprep's log records on standard error: warnings by default, -v info, -vv debug,
    -q errors only."""
    import logging

    level = logging.ERROR if quiet else {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)
    logger = logging.getLogger("meshprep")
    logger.setLevel(level)
    if not any(getattr(h, "_meshprep", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("meshprep: %(levelname)s: %(message)s"))
        handler._meshprep = True
        logger.addHandler(handler)
    logger.propagate = False


class PipelineOrder(click.Group):
    """Lists commands in pipeline order, not alphabetically."""

    def list_commands(self, ctx):
        return list(self.commands)


# -- options from records --------------------------------------------------------------------

def _param_option(dest, p, flag, aliases=(), run=False):
    """A click option for parameter ``p`` spelt ``flag`` (and ``aliases``), stored as ``dest``."""
    names = [dest, flag, *aliases] + ([p.short] if p.short else [])
    help_text = p.describe(run)
    if p.type is bool:
        default = p.default_for(run)
        if default:
            return click.Option([dest, f"{flag}/--no-{flag[2:]}"], default=True, show_default=True, help=help_text)
        return click.Option(names, is_flag=True, default=False, help=help_text)
    if p.choices:
        kind = click.Choice([str(c) for c in p.choices])
    else:
        kind = {int: click.INT, float: click.FLOAT}.get(p.type, click.STRING)
    required = p.required and p.default_for(run) is None
    return click.Option(names, type=kind, default=None, required=required, help=help_text,
                        metavar=p.placeholder if not p.choices else None)


def _port_param(dest, ports, required):
    """A click argument or option for the artefact ``ports`` (one port, or the ports of
    several variants that share a spelling)."""
    from meshprep.pipelines.artefacts import KINDS

    port = ports[0]
    folder = KINDS[port.kind].folder
    path = click.Path(file_okay=not folder, dir_okay=folder)
    helps = list(dict.fromkeys(p.help for p in ports if p.help))
    text = "; or ".join(helps) + ("." if helps else "")
    if port.cli.startswith("-"):
        names = [dest, port.cli] + (["--output"] if port.cli == "-o" else [])
        return click.Option(names, type=path, multiple=port.multiple, required=required, help=text)
    return click.Argument([dest], type=path, required=required, nargs=-1 if port.multiple else 1,
                          metavar=port.cli)


def stage_command(records, registry):
    """The click command of one stage (or of several variants of one, as ``sky`` is of the
    ``sky`` and ``probe`` records): its artefacts, its parameters, the parameters it
    exposes of the upstream stages it may run, and ``--report``."""
    from meshprep.pipelines.command import run_command

    main = records[-1]
    params, seen_ports, seen_params = [], {}, {}
    spelt = {}  # command-line spelling -> the ports of every variant spelt so
    for rec in records[::-1]:
        for port in rec.takes + rec.writes:
            if port.cli is not None:
                spelt.setdefault(port.cli, []).append((rec, port))
    for cli_name, pairs in spelt.items():
        seen_ports[cli_name] = f"port_{len(seen_ports)}"
        # required where every variant needs it
        required = len(pairs) == len(records) and all(port.required for _, port in pairs)
        params.append(_port_param(seen_ports[cli_name], [port for _, port in pairs], required))
    for rec in records[::-1]:
        exposed = [registry[port.upstream_stage].param(name) for port in rec.takes if port.cli for name in port.expose]
        for p in [p for p in rec.params if p.cli] + exposed:
            other = seen_params.get(p.option)
            if other is not None:
                if other[0] is not p:
                    raise ValueError(f"{main.name}: option {p.option} declared twice")
                continue
            dest = f"param_{len(seen_params)}"
            seen_params[p.option] = (p, dest)
            params.append(_param_option(dest, p, p.option, p.aliases))
    params.append(_report_option())

    def callback(report=None, **kw):
        chosen = _choose(records, seen_ports, kw)
        inputs = {port.name: kw[seen_ports[port.cli]] for port in chosen.takes if port.cli}
        outputs = {port.name: kw[seen_ports[port.cli]] for port in chosen.writes if port.cli}
        given = {p.name: kw[seen_params[p.option][1]] for p in chosen.params if p.cli}
        upstream = {}
        for port in chosen.takes:
            if port.cli and port.expose:
                up = registry[port.upstream_stage]
                upstream[up.name] = {n: kw[seen_params[up.param(n).option][1]] for n in port.expose}
                upstream[up.name] = {k: v for k, v in upstream[up.name].items() if v is not None}
        with _bars() as bars:
            rep = run_command(chosen, inputs, outputs, given, upstream, registry, bars,
                              extra_outputs=[("--report", report if report != "-" else None)])
        _write_report(report, rep)
        line = chosen.summary(rep) if chosen.summary else ""
        _say(f"wrote {rep['output']}: {line} ({rep.get('seconds', 0.0):.1f} s)" if "output" in rep else line, report)

    doc = main.doc or main.help
    return click.Command(main.name, params=params, callback=callback, help=doc, short_help=main.help)


def _choose(records, ports, kw):
    """The variant whose required inputs were given (one record: that record)."""
    if len(records) == 1:
        return records[0]
    given = [r for r in records if all(kw.get(ports[p.cli]) for p in r.takes if p.cli and p.required)]
    names = " or ".join(next(p.cli for p in r.takes if p.cli and p.required) for r in records)
    if len(given) != 1:
        raise click.UsageError(f"give {names}, not both" if given else f"give {names}")
    return given[0]


def run_command_options(registry):
    """``meshprep run``'s options, from every parameter of every stage it runs."""
    from meshprep.pipelines.registry import run_params

    out = []
    for k, (flag, p, stages) in enumerate(run_params(registry)):
        opt = _param_option(f"run_{k}", p, flag, p.run_aliases, run=True)
        opt.help = f"{', '.join(stages)}: {opt.help}"
        out.append((opt, p))
    return out


def build_cli(registry=None, variants=None):
    """The ``meshprep`` command group for ``registry`` (default: the project's stages)."""
    from meshprep.pipelines.stages import REGISTRY, VARIANTS

    registry = REGISTRY if registry is None else registry
    variants = VARIANTS if variants is None else variants

    @click.group(cls=PipelineOrder, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
    @click.version_option(__version__, "-V", "--version", prog_name="meshprep")
    @click.option("-v", "--verbose", count=True, help="Log what each stage does (-vv: more); before or after the "
                  "command.")
    @click.option("-q", "--quiet", is_flag=True, help="No progress bars, no summary line; errors only; before or "
                  "after the command.")
    def cli(verbose=0, quiet=False):
        """Prepare a huge scanned model and a day of HDR skies for real-time, pre-lit display
        from a fixed viewing region (a VR room, a kiosk, a virtual window).

        Every stage reads the scene manifest or the previous stage's files, takes --report R.json,
        and exits 0 on success, 2 on bad input, 1 on an internal failure.
        """
        _STATE["quiet"] = quiet
        _configure_logging(verbose, quiet)

    for stage in registry.values():
        if stage.command:
            records = [registry[n] for n in variants.get(stage.name, (stage.name,))]
            cli.add_command(stage_command(records, registry))
    cli.add_command(_init_command(), "init")
    cli.add_command(_run_command(registry))
    cli.add_command(_demo_command())
    return cli


def _run_command(registry):
    options = run_command_options(registry)
    params = [click.Argument(["scene"], type=click.Path(dir_okay=False), metavar="SCENE"),
              click.Option(["outdir", "-o", "--output"], required=True, type=click.Path(file_okay=False),
                           help="The run's folder: a sub-folder per stage, report.md, run_report.json. It must be "
                                "new, empty or an earlier run's folder."),
              click.Option(["force", "--force"], is_flag=True, default=False,
                           help="Use OUTDIR even if it is not empty and not a run's folder (the run still never "
                                "writes over its inputs).")]
    params += [opt for opt, _ in options] + [_report_option()]

    def callback(scene, outdir, report=None, force=False, **kw):
        from meshprep.pipelines.run import run_pipeline

        given = {p.name: kw[opt.name] for opt, p in options if kw[opt.name] is not None}
        with _bars() as bars:
            rep = run_pipeline(scene, outdir, progress=bars, registry=registry, force=force,
                               extra_outputs=[("--report", report if report != "-" else None)], **given)
        _write_report(report, rep)
        ran = [s["stage"] for s in rep["stages"] if s["ran"]]
        _say(f"wrote {outdir}/report.md: {len(rep['stages'])} stages in {rep['seconds']:.1f} s; ran "
             f"{', '.join(ran) if ran else 'none'}; cached {len(rep['stages']) - len(ran)}", report)

    stages = [s.name for s in registry.values() if s.in_run]
    return click.Command("run", params=params, callback=callback,
                         short_help=f"Every stage in order ({', '.join(stages)}), cached; a report.",
                         help="Run every stage into OUTDIR/<stage>/, each cached under a content hash of its "
                              "inputs and parameters: a rerun skips what did not change, a changed option reruns "
                              "only the stages that depend on it, and an interrupted run resumes. Each option "
                              "names the stages it sets. Writes OUTDIR/report.md.")


def synopsis(registry=None, width=110):
    """One usage line per command (wrapped, continuation lines indented), generated from the
    click commands the registry makes: the README's command-line section is this text
    (``python -c "from meshprep.cli import synopsis; print(synopsis())"``; a test checks it)."""
    cli = build_cli(registry)
    lines = []
    for name, cmd in cli.commands.items():
        words = [f"meshprep {name}"]
        args = [p for p in cmd.params if isinstance(p, click.Argument)]
        opts = [p for p in cmd.params if isinstance(p, click.Option)]
        words += [(p.metavar or p.name.upper()) + (" ..." if p.nargs == -1 else "") for p in args]
        for p in sorted(opts, key=lambda p: not p.required):
            flag = next((o for o in p.opts if not o.startswith("--")), p.opts[0])  # the short spelling first
            if p.is_flag and p.secondary_opts:
                text = f"{p.opts[0]}/{p.secondary_opts[0]}"
            elif p.is_flag or p.count:
                text = flag
            else:
                meta = p.metavar or (p.type.name.upper() if hasattr(p.type, "name") else "X")
                if isinstance(p.type, click.Choice):
                    meta = "|".join(map(str, p.type.choices))
                elif isinstance(p.type, click.Path):
                    meta = "PATH"
                text = f"{flag} {meta}" + (" ..." if p.multiple else "")
            words.append(text if p.required else f"[{text}]")
        line, indent = "    " + words[0], " " * (4 + len(words[0]) + 1)
        for w in words[1:]:
            if len(line) + 1 + len(w) > width:
                lines.append(line)
                line = indent + w
            else:
                line += " " + w
        lines.append(line)
    return "\n".join(lines)


def _init_command():
    def callback(scans, outdir, site, date=None, timezone=None, units=None, view_from=None, look_at=None, fov=None,
                 pixels=None, pixels_per_degree=None, shadow_steps=None, force=False, report=None):
        from meshprep.pipelines.init import FOV_DEG, init_scene, parse_triple

        def pair(text):
            try:
                w, h = (int(x) for x in text.split(","))
            except ValueError:
                raise InputError(f"--pixels {text!r}: give WIDTH,HEIGHT (whole numbers)") from None
            if not (16 <= w <= 32768 and 16 <= h <= 32768):
                raise InputError(f"--pixels {text!r}: each between 16 and 32768")
            return w, h

        fov_deg = FOV_DEG if fov is None else fov
        size = pair(pixels or "1024,768")
        if pixels_per_degree is not None:  # a display's angular resolution: the window's pixels across the view
            w = round(fov_deg * pixels_per_degree)
            size = (w, max(16, round(w * size[1] / size[0])))
            if not (16 <= size[0] <= 32768 and size[1] <= 32768):
                raise InputError(f"--pixels-per-degree {pixels_per_degree:g} over {fov_deg:g}° gives a window of "
                                 f"{size[0]} x {size[1]} pixels; each side between 16 and 32768 is drawn")
        with _bars() as bars:
            rep = init_scene(list(scans), outdir, parse_triple(site, "--site", 2, 3), date=date, timezone=timezone,
                             units=units, view_from=view_from and parse_triple(view_from, "--view-from"),
                             look_at=look_at and parse_triple(look_at, "--look-at"),
                             fov_deg=fov_deg, pixels=size,
                             shadow_steps=92 if shadow_steps is None else shadow_steps, force=force, progress=bars,
                             report_path=report if report != "-" else None)
        _write_report(report, rep)
        v = rep["view"]
        _say(f"wrote {rep['output']}: {rep['triangles']:,} triangles in {rep['units']} ({rep['units_reason']}); "
             f"{rep['site']['timezone']} ({rep['site']['timezone_reason']}); viewer {v['how']}; "
             f"next: meshprep check {rep['output']}", report)

    from meshprep.formats.meshio import UNITS

    return click.Command("init", callback=callback, params=[
        click.Argument(["scans"], nargs=-1, required=True, metavar="SCAN"),
        click.Option(["outdir", "-o", "--output"], required=True, type=click.Path(file_okay=False),
                     help="The scene folder to write: scene.toml, layout.png, init_report.json (new, empty or an "
                          "earlier init's)."),
        click.Option(["site", "--site"], required=True, metavar="LAT,LON[,ELEV]",
                     help="Where the model stands [deg, deg, m]: the sun's path comes from it."),
        click.Option(["date", "--date"], metavar="YYYY-MM-DD", help="The day to show [default: today]."),
        click.Option(["timezone", "--timezone"], metavar="NAME",
                     help="IANA time zone [default: found from the site]."),
        click.Option(["units", "--units"], type=click.Choice(list(UNITS)),
                     help="The scan's units [default: m for glTF and CityJSON; for other formats m, or mm where the "
                          "scan spans more than 1000 units]."),
        click.Option(["view_from", "--view-from"], metavar="X,Y,Z",
                     help="The viewer's eye [m, the scan's frame scaled to metres; default: south of the model, level "
                          "with its centre, far enough to see it whole]."),
        click.Option(["look_at", "--look-at"], metavar="X,Y,Z", help="The point looked at [default: the model's centre]."),
        click.Option(["fov", "--fov"], type=click.FloatRange(1, 150), metavar="DEG",
                     help="Horizontal field of view through the window [deg; default 50]."),
        click.Option(["pixels", "--pixels"], metavar="W,H", help="The window's pixels [default 1024,768]."),
        click.Option(["pixels_per_degree", "--pixels-per-degree"], type=click.FloatRange(1, 200, min_open=False),
                     metavar="PPD",
                     help="The window's pixels from a display's angular resolution instead: the field of view times "
                          "PPD across, --pixels' aspect (a headset: about 25 for a Meta Quest 3, 34 for an Apple "
                          "Vision Pro); lod's pixel error and cull's sampling then are the headset's pixels."),
        click.Option(["shadow_steps", "--shadow-steps"], type=click.IntRange(1, 1024), metavar="N",
                     help="Sun positions over the sunlit day [default 92, the seed system's]."),
        click.Option(["force", "--force"], is_flag=True, default=False,
                     help="Fill OUTDIR even if it holds files and no meshprep marker."),
        _report_option()],
        help="Write a scene manifest around a scan: its units, the site, the day, and a room and window placed "
             "from a view (by default facing the model from the south). Ground, filler and sky probes are optional "
             "and left out (the day's light then comes from the sun's ephemeris and a clear-sky model); the "
             "manifest says where to add them. Checked before it is written; layout.png shows the placement.",
        short_help="A scene manifest around a scan: units, site, a room and window facing it.")


def _demo_command():
    def callback(outdir, report=None):
        from rich.console import Console

        from meshprep.infra.progress import Bars
        from meshprep.pipelines.demo import demo as run_demo

        with Bars() as bars:
            rep = run_demo(outdir, bars)
        table = rep.pop("table")
        _write_report(report or os.path.join(outdir, "demo_report.json"), rep)
        Console().print(table)
        click.echo(f"pictures: {', '.join(rep['pictures'])}")

    return click.Command("demo", callback=callback, params=[
        click.Option(["outdir", "-o", "--output"], default="meshprep-demo", show_default=True,
                     type=click.Path(file_okay=False), help="The demo's folder (a scene, a run, pictures)."),
        _report_option()],
        help="Synthesise the small scene and run every stage on it (meshprep run); pictures and a summary.",
        short_help="Synthesise the small scene and run every stage on it (meshprep run); pictures and a summary.")


def _fail(message, code):
    sys.stderr.write(message.rstrip().replace("\n", " ") + "\n")
    return code


def greedy_options(registry=None):
    """Options that take several values, as in ``--scan a.ply b.ply``: the command-line
    spelling of every artefact a stage takes several of."""
    from meshprep.pipelines.stages import REGISTRY

    registry = REGISTRY if registry is None else registry
    return tuple(sorted({p.cli for s in registry.values() for p in s.takes if p.multiple and p.cli
                         and p.cli.startswith("-")}))


def positional_counts(registry=None):
    """Per command, how many positional arguments it requires (``split``: FILLER)."""
    from meshprep.pipelines.stages import REGISTRY, VARIANTS

    registry = REGISTRY if registry is None else registry
    out = {"run": 1}
    for name, stage in registry.items():
        if stage.command:
            records = [registry[n] for n in VARIANTS.get(name, (name,))] if registry is REGISTRY else [stage]
            out[name] = min(sum(1 for p in r.takes if p.cli and not p.cli.startswith("-") and p.required)
                            for r in records)
    return out


def expand_greedy(argv, options=None, positionals=None, valued=()):
    """Rewrite ``--scan a b c`` as ``--scan a --scan b --scan c`` (up to the next option).

    Where the command's required positional arguments (``positionals``: command -> count)
    would be missing, the last values of the last such run are left to them: ``split --scan
    a.ply b.ply FILLER -o out.ply`` is ``split FILLER --scan a.ply --scan b.ply -o out.ply``.
    ``valued``: the options that take one value (their value is not a positional argument)."""
    options = greedy_options() if options is None else options
    positionals = positionals or {}
    out, runs, current, skip = [], [], None, False
    command = None
    for arg in argv:
        if command is None and not arg.startswith("-"):
            command = arg
            out.append(arg)
            continue
        if arg in options:
            current = [arg, []]
            runs.append((len(out), current))
            out.append(current)
            continue
        if current is not None and not arg.startswith("-"):
            current[1].append(arg)
            continue
        current = None
        out.append(arg)
    # count the positional arguments outside the runs
    given, skip = 0, False
    for item in out[out.index(command) + 1:] if command in out else []:
        if isinstance(item, list):
            continue
        if skip:
            skip = False
        elif item in valued:
            skip = True
        elif not item.startswith("-"):
            given += 1
    missing = max(0, positionals.get(command, 0) - given)
    if missing and runs:
        _, last = runs[-1]
        moved, last[1] = last[1][len(last[1]) - missing:], last[1][:len(last[1]) - missing]
        out.extend(moved)
    flat = []
    for item in out:
        if isinstance(item, list):
            for v in item[1]:
                flat += [item[0], v]
        else:
            flat.append(item)
    return flat


#: the group's options, accepted after the command name too (``meshprep sky ... -q``)
GLOBAL_FLAGS = ("-q", "--quiet", "-v", "-vv", "-vvv", "--verbose")


def hoist_global_flags(argv, valued=()):
    """Move the group's -q/-v flags given after the command name to before it, where click
    reads them; a value of an option (``valued``) and everything after ``--`` stay."""
    head, rest, command, skip = [], [], None, False
    for k, arg in enumerate(argv):
        if command is None:
            head.append(arg)
            if not arg.startswith("-"):
                command = arg
            continue
        if arg == "--":
            rest += argv[k:]
            break
        if skip:
            skip = False
        elif arg in GLOBAL_FLAGS:
            head.insert(len(head) - 1, arg)
            continue
        elif arg in valued:
            skip = True
        rest.append(arg)
    return head + rest


def positional_outputs(argv, cli):
    """``-o DIR``/``--output DIR`` for a command whose output folder is positional (``synth
    OUTDIR``), turned into that positional argument: every command that writes takes -o."""
    command = next((a for a in argv if not a.startswith("-")), None)
    cmd = cli.commands.get(command)
    if cmd is None or not any(isinstance(p, click.Argument) and p.name.startswith("port_") and p.metavar == "OUTDIR"
                              for p in cmd.params):
        return argv
    out = list(argv)
    for flag in ("-o", "--output"):
        if flag in out[out.index(command) + 1:]:
            at = out.index(flag, out.index(command) + 1)
            if at + 1 < len(out):
                value = out[at + 1]
                del out[at:at + 2]
                out.append(value)
    return out


def valued_options(cli):
    """The option spellings of every command of ``cli`` that take one value."""
    out = set()
    for cmd in cli.commands.values():
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.is_flag and not p.count:
                out.update(p.opts)
    return tuple(sorted(out))


def main(argv=None, registry=None):
    """Entry point: run the command line and map failures to exit statuses."""
    cli = build_cli(registry)
    valued = valued_options(cli)
    argv = hoist_global_flags(sys.argv[1:] if argv is None else list(argv), valued)
    argv = positional_outputs(argv, cli)
    argv = expand_greedy(argv, greedy_options(registry), positional_counts(registry), valued)
    try:
        cli.main(args=argv, prog_name="meshprep", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        return _fail("meshprep: aborted", EXIT_INTERNAL)
    except click.exceptions.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else "meshprep"
        return _fail(f"{cmd}: error: {exc.format_message()} (see '{cmd} --help')", EXIT_INPUT)
    except click.exceptions.ClickException as exc:
        return _fail(f"meshprep: error: {exc.format_message()}", EXIT_INPUT)
    except InputError as exc:
        return _fail(f"meshprep: error: {exc}", EXIT_INPUT)
    except KeyboardInterrupt:
        return _fail("meshprep: interrupted", EXIT_INTERNAL)
    except Exception as exc:  # internal failure: one line, traceback on request
        if os.environ.get("MESHPREP_DEBUG"):
            traceback.print_exc()
        return _fail(f"meshprep: internal error: {type(exc).__name__}: {exc} "
                     "(set MESHPREP_DEBUG=1 for the traceback)", EXIT_INTERNAL)
    return EXIT_OK


def entry():
    """Console-script entry: exit with :func:`main`'s status."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
