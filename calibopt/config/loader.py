"""Reading study files: YAML with duplicate keys refused and line numbers in the errors, then the typed study."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from calibopt.config.builders import study_from_dict
from calibopt.config.fields import _short
from calibopt.errors import ConfigError
from calibopt.sections import (
    Study,
)


class _StudyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (the last one would win silently)."""

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ConfigError(f"line {key_node.start_mark.line + 1}", f"key {_short(key)} is given twice "
                                  f"(first at line {seen[key] + 1})", "keep one of them")
            try:
                seen[key] = key_node.start_mark.line
            except TypeError:  # an unhashable key; the mapping constructor reports it
                pass
        return super().construct_mapping(node, deep=deep)


def parse_yaml(text: str, source: str = "<study>") -> Any:
    """Parse study YAML (duplicate keys refused); a syntax error is a ConfigError naming the line."""
    try:
        return yaml.load(text, Loader=_StudyLoader)  # noqa: S506 - a SafeLoader subclass
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc.path}", exc.problem, exc.fix) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(source, f"not valid YAML{where}: {getattr(exc, 'problem', exc)}",
                          "fix the YAML syntax") from None


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; a missing or unreadable file or a syntax error is a ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "file not found", "check the path")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"not UTF-8 text (byte {exc.start})", "save the study as UTF-8") from None
    except OSError as exc:
        raise ConfigError(str(p), f"cannot be read ({exc.strerror})", "check the path and its permissions") from None
    return parse_yaml(text, str(p))


def load_study(path: str | Path, need_maneuver: bool = True) -> Study:
    """Load and check a study file."""
    return study_from_dict(load_yaml(path), default_name=Path(path).stem, need_maneuver=need_maneuver,
                           base_dir=Path(path).resolve().parent)
