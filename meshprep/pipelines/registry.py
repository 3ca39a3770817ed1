"""The building blocks of the stage registry (:mod:`meshprep.pipelines.stages`).

A stage is one record: its name, its parameters, the artefacts it takes and writes, its
function and its summary line. Everything else is generated from the records — the click
commands (:mod:`meshprep.cli`), ``meshprep run``'s options, its cache keys and its report
(:mod:`meshprep.pipelines.run`) — so a parameter is declared once, with one name, one
default, one unit, its bounds and its help, and checked in one place (:meth:`Param.check`)
whether it comes from the command line or from a Python call.

A stage function has one shape::

    function(inputs: dict, params: dict, progress) -> (outputs: dict, report: dict)

``inputs`` holds the artefacts of the record's ``takes`` by name (loaded objects: meshes,
the scene, the lapse table), ``params`` every parameter of the record, checked and with
its default filled in; ``outputs`` holds the artefacts of ``writes`` by name. Stage
functions compute; writing files is the artefact writers' work
(:mod:`meshprep.pipelines.artefacts`), done by whoever runs the stage.
"""

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Callable

from meshprep.infra.errors import InputError
from meshprep.infra.progress import Silent

#: a parameter whose ``meshprep run`` default is its own default
SAME = object()


@dataclass(frozen=True, eq=False)
class Param:
    """One parameter of a stage, declared once.

    Attributes
    ----------
    name : str — the Python name (keyword of the stage call, key of the report and of the
        cache key); the command line spells it ``--name-with-dashes`` unless ``flag`` says
        otherwise
    type : int, float, bool or str (the value's type after parsing)
    default : the value when none is given (None: "not given", the stage derives it;
        ``derived`` says how, for the help)
    help : one line for ``--help``
    unit : the unit, shown in the help as ``[m]``
    low, high : inclusive bounds; ``above``: an exclusive lower bound (``> 0``)
    choices : allowed values (of ``type``)
    parse : command-line text -> value, for values that are not a plain number (a list of
        times, a vector, a size); it raises InputError naming the option
    normalise : a value given from Python (not text) -> the checked value, for such types
    format : value -> its text in the help (default: the value as it is written)
    metavar : the value's placeholder in the help (default: N for whole numbers, X for
        numbers, TEXT for text)
    required : the stage cannot run without it
    flag, aliases, short : the option's spelling, older spellings still accepted, a
        one-letter form (``-j``)
    cli : offered by the stage's own command
    run : offered by ``meshprep run``; ``run_default`` its default there where it differs
        (e.g. validation on), ``run_flag`` / ``run_aliases`` its spelling there
    cache : part of the stage's cache key (False where results do not depend on it, as
        for the thread count)
    """

    name: str
    type: type
    default: Any = None
    help: str = ""
    unit: str = ""
    low: float | None = None
    high: float | None = None
    above: float | None = None
    choices: tuple = ()
    parse: Callable | None = None
    normalise: Callable | None = None
    format: Callable | None = None
    derived: str = ""
    metavar: str | None = None
    required: bool = False
    flag: str | None = None
    aliases: tuple = ()
    short: str | None = None
    cli: bool = True
    run: bool = True
    run_default: Any = SAME
    run_flag: str | None = None
    run_aliases: tuple = ()
    cache: bool = True

    @property
    def option(self):
        """The stage command's spelling: ``--name-with-dashes`` unless ``flag`` is set."""
        return self.flag or "--" + self.name.replace("_", "-")

    @property
    def named(self):
        """How messages name the parameter: its option and any older spelling."""
        return self.option + (f" (or {', '.join(self.aliases)})" if self.aliases else "")

    @property
    def run_option(self):
        """``meshprep run``'s spelling."""
        return self.run_flag or self.option

    def default_for(self, run=False):
        return self.default if not run or self.run_default is SAME else self.run_default

    def check(self, value):
        """``value`` converted to :attr:`type` and within bounds; None stays None where the
        parameter has a derived default. Raises :class:`InputError` naming the option."""
        if value is None:
            if self.required:
                raise InputError(f"{self.named} is required: {self.help}")
            return None
        if isinstance(value, str) and self.parse is not None:
            value = self.parse(value)
        elif self.normalise is not None:
            value = self.normalise(value)
        elif self.type is bool:
            if not isinstance(value, (bool, int)) or value not in (0, 1):
                raise InputError(f"{self.named} must be true or false, got {value!r}")
            value = bool(value)
        elif self.type in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                try:
                    value = self.type(value)
                except (TypeError, ValueError):
                    raise InputError(f"{self.named} must be a number, got {value!r}") from None
            if not math.isfinite(float(value)):
                raise InputError(f"{self.named} must be finite, got {value!r}")
            if self.type is int:
                if float(value) != int(value):
                    raise InputError(f"{self.named} must be a whole number, got {value!r}")
                value = int(value)
            else:
                value = float(value)
        elif self.type is str and self.parse is None and not isinstance(value, str):
            raise InputError(f"{self.named} must be text, got {value!r}")
        unit = f" {self.unit}" if self.unit else ""
        if self.choices and value not in self.choices:
            raise InputError(f"{self.named} must be one of {', '.join(map(str, self.choices))}, got {value!r}")
        if self.low is not None and value < self.low:
            raise InputError(f"{self.named} must be >= {self.low}{unit}, got {value}")
        if self.high is not None and value > self.high:
            raise InputError(f"{self.named} must be <= {self.high}{unit}, got {value}")
        if self.above is not None and not value > self.above:
            raise InputError(f"{self.named} must be > {self.above}{unit}, got {value}")
        return value

    def describe(self, run=False):
        """The help line: the help, then [unit; bounds; default]."""
        facts = [self.unit] if self.unit else []
        if self.low is not None:
            facts.append(f">= {_plain(self.low)}")
        if self.above is not None:
            facts.append(f"> {_plain(self.above)}")
        if self.high is not None:
            facts.append(f"<= {_plain(self.high)}")
        default = self.default_for(run)
        show = self.format or _plain
        if self.type is not bool:
            if default is not None:
                facts.append(f"default {show(default)}")
            elif self.derived:
                facts.append(f"default: {self.derived}")
        if not run and self.run and self.run_default is not SAME and self.run_default != self.default:
            # the same option, another default in a run: said where the stand-alone command is
            facts.append(f"meshprep run: {show(self.run_default) if self.type is not bool else self.run_default}")
        text = self.help.rstrip(".")
        return text + (f" [{'; '.join(facts)}]" if facts else "")

    @property
    def placeholder(self):
        if self.metavar:
            return self.metavar
        return {int: "N", float: "X"}.get(self.type, "TEXT")


def _plain(value):
    if isinstance(value, float) and value == int(value) and abs(value) < 1e15:
        return str(int(value)) if value >= 1 else repr(value)
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


@dataclass(frozen=True, eq=False)
class Port:
    """An artefact a stage takes or writes.

    Attributes
    ----------
    name : the key in the stage function's ``inputs`` / ``outputs``
    kind : the artefact's kind, a key of :data:`meshprep.pipelines.artefacts.KINDS` (how it is
        read and written)
    help : one line for ``--help``
    cli : how the stage's command names it: ``"ARG"`` (a positional argument of that
        metavar), an option (``"--scene"``, ``"-o"``), or None (not on the command line)
    required : the command needs it (else the stage makes do without it, or ``upstream``
        supplies it)
    multiple : several files (a list)
    upstream : where the artefact comes from when the command line does not give it, and in
        ``meshprep run``: ``"scene"`` (the manifest), ``"scene.chunks"`` /
        ``"scene.ground"`` / ``"scene.filler"`` / ``"scene.probes"`` (the files it names),
        or ``"<stage>.<output>"`` (another stage's output, computed by that stage)
    file : where ``meshprep run`` writes it in the stage's folder (``""``: the folder itself)
    expose : parameters of the upstream stage that this stage's command offers too, for
        when it runs that stage itself
    sections : for the manifest (``upstream="scene"``), the sections of it the stage reads
        (``("model", "room")``): its cache key in ``meshprep run`` covers those alone, so
        that a change of the sky or the day does not rerun the geometry; None, all of it
    """

    name: str
    kind: str
    help: str = ""
    cli: str | None = None
    required: bool = True
    multiple: bool = False
    upstream: str | None = None
    file: str | None = None
    expose: tuple = ()
    sections: tuple | None = None

    @property
    def upstream_stage(self):
        """The name of the stage whose output this is, or None (the scene, the command line)."""
        if self.upstream is None or self.upstream == "scene" or self.upstream.startswith("scene."):
            return None
        return self.upstream.split(".")[0]


@dataclass(frozen=True, eq=False)
class Stage:
    """One stage of the pipeline: the record every generated piece reads.

    Attributes
    ----------
    name : the command's name and the folder's name in ``meshprep run``
    help : one line (``meshprep --help``); ``doc`` : the command's own help text
    function : ``(inputs, params, progress) -> (outputs, report)``
    params : tuple of :class:`Param`
    takes, writes : tuple of :class:`Port`
    summary : report -> one line of the figures the stage measured (the command's last line
        after "wrote ...", and ``meshprep run``'s report.md)
    in_run : a stage of ``meshprep run``
    command : has a command of its own (else it is part of another's, as ``probe`` is of
        ``sky``)
    when : the boolean parameter that turns the stage on in ``meshprep run`` (None: always
        on); ``passes`` : (output, input) pairs — what a downstream stage takes instead of
        the output while the stage is off (``refine``'s mesh is cull's mesh then)
    precheck : called before any input is read: refuses an environment the stage cannot
        run in (``view`` without a display)
    """

    name: str
    help: str
    function: Callable
    params: tuple = ()
    takes: tuple = ()
    writes: tuple = ()
    summary: Callable | None = None
    doc: str = ""
    in_run: bool = True
    command: bool = True
    precheck: Callable | None = None
    when: str | None = None
    passes: tuple = ()

    def enabled(self, params):
        """Whether the stage runs with ``params`` (its resolved parameters): always, unless
        ``when`` names a boolean parameter that is off."""
        return self.when is None or bool(params.get(self.when))

    def passed(self, output):
        """The input port that stands for ``output`` when the stage does not run (``passes``)."""
        for out, port in self.passes:
            if out == output:
                return self.take(port)
        raise KeyError(f"stage {self.name!r} does not pass its {output!r} on when it does not run")

    def _named(self, items, name, missing):
        for p in items:
            if p.name == name:
                return p
        raise KeyError(f"stage {self.name!r} {missing} {name!r}")

    def take(self, name):
        return self._named(self.takes, name, "takes no")

    def param(self, name):
        return self._named(self.params, name, "has no parameter")

    def output(self, name):
        return self._named(self.writes, name, "writes no")

    def resolve(self, given=None, run=False):
        """Every parameter's value: ``given`` (by name) checked, the rest their default
        (``meshprep run``'s where ``run``). Unknown names are a TypeError, as for a
        function call."""
        given = dict(given or {})
        unknown = set(given) - {p.name for p in self.params}
        if unknown:
            raise TypeError(f"{self.name}() got unexpected parameter(s) {', '.join(sorted(unknown))}; it takes "
                            f"{', '.join(p.name for p in self.params) or 'none'}")
        out = {}
        for p in self.params:
            value = given.get(p.name)
            out[p.name] = p.check(p.default_for(run) if value is None else value)
        return out

    def __call__(self, inputs=None, progress=None, **params):
        """Run the stage from Python: ``stage(inputs, progress, **params) -> (outputs,
        report)``, the parameters checked as on the command line."""
        inputs = dict(inputs or {})
        for port in self.takes:
            if port.required and port.upstream is None and inputs.get(port.name) is None:
                raise InputError(f"{self.name}: no {port.name} given ({port.help})")
            inputs.setdefault(port.name, None)
        return self.function(inputs, self.resolve(params), progress or Silent())

    def with_params(self, *extra):
        """A copy of this record with more parameters (for tests and extensions)."""
        return dataclasses.replace(self, params=self.params + tuple(extra))


def stage_key(stage, params, sources, version):
    """The cache key of one stage run: a BLAKE2b digest of the stage's name, the code
    version, every cached parameter's value and the keys (or file digests) of every
    artefact it takes (``sources``: port name -> key)."""
    parts = [stage.name, version, {p.name: params[p.name] for p in stage.params if p.cache},
             {name: sources[name] for name in sorted(sources)}]
    return hashlib.blake2b(json.dumps(parts, sort_keys=True, default=str).encode(), digest_size=16).hexdigest()


def run_params(registry):
    """``meshprep run``'s options: a list of (option spelling, Param, [stage names]) in
    pipeline order, one per distinct parameter (a Param object shared by several stages —
    the seed, the threads — is one option). Two different parameters with one spelling
    are an error of the registry."""
    table = []
    seen = {}
    for stage in registry.values():
        if not stage.in_run:
            continue
        for p in stage.params:
            if not p.run:
                continue
            flag = p.run_option
            if flag in seen:
                other, stages = seen[flag]
                if other is not p:
                    raise ValueError(f"run option {flag} is declared twice ({stages[0]} and {stage.name}); "
                                     "share one Param or give one a run_flag")
                stages.append(stage.name)
                continue
            seen[flag] = (p, [stage.name])
            table.append((flag, p, seen[flag][1]))
    return table
