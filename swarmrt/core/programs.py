"""Controller programs found by reference, checked against the `Controller` protocol and
loaded once per process.

A reference (`controller.program`) names, in this order of lookup:
- a file: a path ending in `.py` (the world loader made it absolute, from the world
  file's folder), loaded as a module of its own;
- a module in `agents/` (`apf`);
- a name in the `swarmrt.controllers` entry-point group (an installed package's law);
- an importable module (`my_pkg.my_law`).
Any of them may end in `:attr` to name an object inside the module (a class instance
that has `Params`, `initial_memory` and `control`). The same lookup finds other objects by
reference, such as a policy (agents/policy.py).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from agents.interface import Body, Command, Knowledge

ENTRY_POINTS = "swarmrt.controllers"
PROTOCOL = "the Controller protocol of agents/interface.py"


class ProgramError(Exception):
    """A reference that names nothing loadable, or a program that does not meet the protocol."""


@dataclass(frozen=True)
class Program:
    """A loaded controller program: its reference, what implements it and its parameters' type."""

    ref: str
    impl: Any
    params_type: type

    def params(self, values: Mapping[str, Any]) -> Any:
        """Its `Params` from checked values (the keys not given keep their defaults)."""
        return self.params_type(**values)

    def initial_memory(self, params: Any, body: Body) -> Any:
        return self.impl.initial_memory(params, body)

    def control(self, params: Any, body: Body, knowledge: Knowledge, memory: Any) -> tuple[Command, Any]:
        return self.impl.control(params, body, knowledge, memory)

    def control_batch(
        self, params: Any, body: Body, knowledges: Sequence[Knowledge], memories: Sequence[Any]
    ) -> list[tuple[Command, Any]]:
        """`control` of many agents with these params and body, in order: the program's own
        `control_batch` if it has one (the same results, for all at once), else one by one."""
        batch = getattr(self.impl, "control_batch", None)
        if batch is not None:
            return batch(params, body, knowledges, memories)
        control = self.impl.control
        return [control(params, body, k, m) for k, m in zip(knowledges, memories)]


_LOADED: dict[str, Program] = {}


def load_program(ref: str) -> Program:
    """The program a reference names (cached); ProgramError if none or if it breaks the protocol."""
    program = _LOADED.get(ref)
    if program is None:
        impl = load_object(ref, ENTRY_POINTS)
        problems = protocol_problems(impl)
        if problems:
            raise ProgramError(f"does not meet {PROTOCOL}: {'; '.join(problems)}")
        program = _LOADED[ref] = Program(ref, impl, impl.Params)
    return program


def protocol_problems(impl: Any) -> list[str]:
    """What a would-be program lacks, one phrase each (empty: it meets the protocol)."""
    problems = []
    params = getattr(impl, "Params", None)
    if not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        problems.append("no Params dataclass (its parameters; an empty one if it has none)")
    for name, args in (("initial_memory", ("params", "body")), ("control", ("params", "body", "knowledge", "memory"))):
        fn = getattr(impl, name, None)
        if not callable(fn):
            problems.append(f"no {name}({', '.join(args)})")
            continue
        try:
            inspect.signature(fn).bind(*args)
        except TypeError:
            problems.append(f"{name} cannot be called as {name}({', '.join(args)})")
        except ValueError:
            pass  # a builtin without a signature: it is called and may fail then
    return problems


def split_ref(ref: str) -> tuple[str, str]:
    """(module or file, attribute path) of `target[:attr]`."""
    target, colon, attr = ref.rpartition(":")
    return (target, attr) if colon and target and attr.replace(".", "").isidentifier() else (ref, "")


def load_object(ref: str, group: str | None = None) -> Any:
    """What `target[:attr]` names: a file, a module in agents/, an entry point of `group`, a module."""
    target, attr = split_ref(ref)
    try:
        obj = _load_target(target, group)
        for part in attr.split(".") if attr else ():
            obj = getattr(obj, part)
    except ProgramError:
        raise
    except AttributeError as exc:
        raise ProgramError(f"no {attr!r} in it ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - the user's module failed to import: say how, in one line
        raise ProgramError(f"cannot import it: {type(exc).__name__}: {exc}") from None
    return obj


def _load_target(target: str, group: str | None) -> Any:
    if target.endswith(".py"):
        return _from_file(Path(target))
    if target.isidentifier() and _module_exists(f"agents.{target}"):
        return importlib.import_module(f"agents.{target}")
    if group is not None:
        found = entry_points(group=group, name=target)
        if found:
            return next(iter(found)).load()
    if not _module_exists(target):
        where = f", no entry point {target!r} in {group}" if group else ""
        raise ProgramError(f"no such program (not a module in agents/{where}, no importable module, not a .py file)")
    return importlib.import_module(target)


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a parent package that does not exist, an empty name
        return False


def _from_file(path: Path) -> Any:
    """A .py file as a module of its own, registered under a name made from its path (so
    its dataclasses resolve their annotations, and it is loaded once)."""
    path = path.resolve()
    name = f"swarmrt_program_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    if not path.is_file():
        raise ProgramError(f"no such file ({path})")
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ProgramError(f"cannot load {path} as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
