"""SocialNav-MoE reproduction: data, models, training stages, evaluation and reports.

Importing the package is cheap: torch, transformers and trl are imported inside the
subcommand that needs them (see ``socialnav_moe.cli``).
"""

__version__ = "0.1.0"
