"""What the CLI resolves once for a subcommand: the config, its profile, the profile's typed
settings (:mod:`socialnav_moe.settings`) and its plan (:class:`socialnav_moe.plan.Study`)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from socialnav_moe import config
from socialnav_moe.plan import Study
from socialnav_moe.settings import ProfileSettings, profile_settings


@dataclasses.dataclass(frozen=True)
class Context:
    """What the CLI resolves once for a subcommand from the validated config: the config file,
    the profile, its typed settings and its plan (``plan.Study``). No handler reads the raw
    config. ``profile``, ``settings`` and ``study`` are None where an optional config was not
    found (the stage then uses the defaults of this module); ``explicit``: ``--config`` or
    ``--profile`` was given on the command line."""

    config_file: str | None
    profile: str | None
    settings: ProfileSettings | None
    explicit: bool = False
    study: Study | None = None   # the profile's recipes, tables and seeds (None without a config)

    @property
    def action_regex(self) -> re.Pattern:
        """The settings' action question (the built-in phrases without a config)."""
        return self.settings.action_regex if self.settings else config.action_question_regex()


def load_context(config_file: str | None, profile: str | None, *, required: bool = True,
                 explicit: bool = False) -> Context:
    """The :class:`Context` of ``config_file`` (default: ./config.yaml) and ``profile`` (default:
    the config's). Without a config file: an error if ``required``, else an empty context."""
    path = config_file or "config.yaml"
    if config_file is None and not required and not Path(path).is_file():
        return Context(None, profile, None, explicit)
    cfg = config.load(path)
    name = profile or cfg["profile"]
    if name not in cfg["profiles"]:
        raise config.ConfigError(path, f"no profile {name!r} (one of {', '.join(cfg['profiles'])})",
                                 record="profile")
    return Context(str(path), name, profile_settings(cfg, name), explicit, Study.of(cfg, name))
