"""The example studies shipped with calibopt (``calibopt init --list``) and the commented template."""

from __future__ import annotations

import re
from importlib import resources

from calibopt.config import parse_yaml, study_from_dict
from calibopt.errors import ConfigError


def _studies():
    return resources.files("calibopt").joinpath("studies")


def list_examples() -> dict[str, str]:
    """``name -> description`` of every shipped example study."""
    import yaml

    out = {}
    for f in sorted(_studies().iterdir(), key=lambda f: f.name):
        if f.name.endswith(".yaml"):
            data = yaml.safe_load(f.read_text(encoding="utf-8")) or {}
            out[f.name[:-5]] = str(data.get("description", "")).strip()
    return out


def example_text(name: str) -> str:
    """The YAML text of the example study ``name``."""
    names = list_examples()
    if name not in names:
        raise ConfigError("--example", f"no example study {name!r}", f"choose one of {', '.join(names)}")
    return _studies().joinpath(f"{name}.yaml").read_text(encoding="utf-8")


def load_example(name: str, need_maneuver: bool = True):
    """The example study ``name`` as a checked :class:`calibopt.sections.Study`."""

    return study_from_dict(parse_yaml(example_text(name), name), name, need_maneuver)


def template_text(name: str = "my_study") -> str:
    """The commented template of every section, with ``name`` as the study's name."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name) or "my_study"
    text = resources.files("calibopt").joinpath("templates/study.yaml").read_text(encoding="utf-8")
    return text.replace("name: my_study", f"name: {safe}", 1)
