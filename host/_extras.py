"""What an installation may lack for a command (an optional extra, or a source checkout), said in one line."""

from __future__ import annotations

import importlib.util

DIST = "tendon-compliance"  # the name pip knows the project by (pyproject.toml)

# The optional dependencies by top-level import name, and the extra of pyproject.toml that brings each in.
EXTRA_OF = {
    "platformio": "firmware", "SCons": "firmware", "unicorn": "firmware", "elftools": "firmware",
    "mkdocs": "docs", "material": "docs",
    "mcap": "mcap", "mcap_ros2": "mcap", "mcap_protobuf": "mcap", "foxglove_schemas_protobuf": "mcap",
    "rerun": "view", "rerun_bindings": "view",
    "ray": "cluster",
}

# what to name in the message where the import name is not the package pip installs (mkdocs comes with the theme)
PIP_NAME = {"elftools": "pyelftools", "SCons": "scons", "material": "mkdocs-material", "mkdocs": "mkdocs-material",
            "mcap_ros2": "mcap-ros2-support", "mcap_protobuf": "mcap-protobuf-support",
            "foxglove_schemas_protobuf": "foxglove-schemas-protobuf", "rerun": "rerun-sdk",
            "rerun_bindings": "rerun-sdk"}


class Unavailable(Exception):
    """A command this installation cannot run. `reason` completes a sentence whose subject is the command, so the
    CLI can say "host train needs ..." while a library caller still reads a whole sentence."""

    def __init__(self, reason: str, subject: str = "this"):
        super().__init__(f"{subject} {reason}")
        self.reason = reason

    def said_for(self, command: str) -> str:
        return f"{command} {self.reason}"


class MissingExtra(Unavailable, ImportError):
    """An optional dependency is not installed; an ImportError too, so `except ImportError` keeps working."""

    def __init__(self, module: str, extra: str, subject: str = "this"):
        Unavailable.__init__(self, f"needs the '{extra}' extra ({PIP_NAME.get(module, module)} is not installed): "
                                   f"pip install '{DIST}[{extra}]'", subject)
        self.name, self.extra = module, extra


class NeedsCheckout(Unavailable):
    """Building firmware needs its C++ sources and platformio.ini, which the wheel does not carry."""

    def __init__(self, subject: str = "this", doing: str = "builds firmware from its sources"):
        super().__init__(f"{doing}, which an installed package does not carry: run it from a clone of the "
                         "repository (git clone, then `make setup` or pip install -e '.[firmware]')", subject)


def need(module: str, extra: str | None = None, subject: str = "this") -> None:
    """Raise MissingExtra unless `module` can be imported; the extra defaults to the one EXTRA_OF names."""
    top = module.split(".")[0]
    if importlib.util.find_spec(top) is None:
        raise MissingExtra(top, extra or EXTRA_OF[top], subject)


def explain(exc: BaseException) -> Unavailable | None:
    """`exc` itself when it is Unavailable, the MissingExtra a ModuleNotFoundError of an optional dependency stands
    for, else None (a core module missing is a broken installation, and its traceback should stay)."""
    if isinstance(exc, Unavailable):
        return exc
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    top = exc.name.split(".")[0]
    return MissingExtra(top, EXTRA_OF[top]) if top in EXTRA_OF else None


def command_words(parser, argv: list[str]) -> str:
    """The subcommand path typed, e.g. "host bench firmware", for messages about it (options and operands left out)."""
    import argparse

    words, p = [parser.prog], parser
    for token in argv:
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or token not in subs[0].choices:
            break
        words.append(token)
        p = subs[0].choices[token]
    return " ".join(words)
