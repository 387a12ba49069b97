# Shared helpers of the rules: the CLI call, the profile each output path names, and the
# settings each stage reads (its params).

import json
import os
from pathlib import Path

# The MLflow store every job logs its run to (created once by rule mlflow_store, before any job).
STORE = "results/mlflow.db"


def _python():
    """The interpreter of the environment that runs Snakemake (make installs the package there),
    spelled one way: `snakemake` (python3 shebang) and `python -m snakemake` must give the same
    shell commands, or Snakemake sees changed code and reruns everything. A cluster job with an
    environment of its own sets SOCIALNAV_PYTHON=python."""
    if "SOCIALNAV_PYTHON" in os.environ:
        return os.environ["SOCIALNAV_PYTHON"]
    env_python = Path(sys.prefix) / "bin" / "python"
    return str(env_python) if env_python.exists() else sys.executable


PY = f"{_python()} -m socialnav_moe"


def cli(stage):
    """The shell prefix of one stage: its subcommand with the workflow's config and profile.

    ``exec``: the job's shell becomes the stage's Python process, so that a job killed from
    outside (Snakemake's own cancel, a cluster's time limit, a user's ``kill``) cannot leave an
    orphan Python process that writes its output after Snakemake has marked the job failed."""
    return (f"OMP_NUM_THREADS={{threads}} exec {PY} {stage} --config {CONFIGFILE}"
            " --profile {wildcards.profile}")


def settings(profile):
    """The typed settings of ``profile`` (socialnav_moe.settings)."""
    from socialnav_moe.settings import profile_settings

    return profile_settings(config, profile)


wildcard_constraints:
    profile="smoke|tiny|paper",


# The config each stage reads (the handler of its subcommand, cli.py): dotted paths, the job's
# wildcards filled in, or a function of the wildcards giving one. Each rule that runs a stage
# passes its stage's as `params: settings=stage_params(stage)`, so that Snakemake's params trigger
# reruns a job whose settings changed (and, through its new output, what depends on it) and no
# other: a setting of another profile, stage or table is not in its params.
_P = "profiles.{profile}"  # the job's profile
_AQ = "action_question"  # the phrases that find the action turn of records without turn kinds


def _table_rows(w):
    """A table's ablation rows; the claims table reads every table."""
    return "ablations" if w.table == "claims" else f"ablations.{w.table}"


STAGE_SETTINGS = {
    "synth": [f"{_P}.data"],  # image_size, sizes, seed, annotator
    "import-snei": [f"{_P}.data", _AQ],
    "augment": [f"{_P}.augment"],
    "tokenizer": [f"{_P}.model.text.vocab_size"],
    "pretrain-vision": [f"{_P}.pretrain_vision", f"{_P}.model.vision", _AQ],  # _AQ: its linear probe
    "pretrain-lm": [f"{_P}.train.pretrain_lm", f"{_P}.model.text"],
    "align": [f"{_P}.train.align", f"{_P}.model"],  # model sizes (smoke/tiny) or checkpoints (paper)
    "sft": [f"{_P}.train.sft", _AQ],
    "rft": [f"{_P}.train.rft", f"{_P}.metrics", _AQ],  # metrics: the SSR reward's scorer
    "moeft": [f"{_P}.train.moeft", _AQ],
    "evaluate": [f"{_P}.eval", f"{_P}.metrics", _AQ],  # BERTScore falls back to the SSR scorer
    "report-data": [f"{_P}.augment.seed"],  # the augmentation figure
    "report-table": [f"{_P}.seeds", f"{_P}.table_seeds", "final", _table_rows],  # `report --tables T`
    "report": [f"{_P}.seeds", f"{_P}.table_seeds", "final", "ablations"],
}


def config_value(path):
    """The config value at a dotted path (None where a key is absent)."""
    value = config
    for key in path.split("."):
        value = value.get(key) if isinstance(value, dict) else None
    return value


def stage_params(stage):
    """A function of the wildcards: the settings ``stage`` reads, as canonical (sorted) JSON."""
    def settings_json(wildcards):
        paths = [p(wildcards) if callable(p) else p.format(**dict(wildcards.items()))
                 for p in STAGE_SETTINGS[stage]]
        return json.dumps({p: config_value(p) for p in paths}, sort_keys=True,
                          separators=(",", ":"))
    return settings_json
