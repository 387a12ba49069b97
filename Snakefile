# SocialNav-MoE reproduction: every stage of the paper as a rule (docs/architecture.md).
#   snakemake --cores 2 reports/all                       # the whole report, default profile
#   snakemake --cores 2 --config profile=smoke -- reports/all
import sys

from socialnav_moe import config as C

configfile: "config.yaml"

try:
    C.validate(config, workflow.configfiles[-1] if workflow.configfiles else "config.yaml")
except C.ConfigError as err:
    print(f"error: {err}", file=sys.stderr)
    sys.exit(1)

PROFILE = config["profile"]
CONFIGFILE = workflow.configfiles[-1] if workflow.configfiles else "config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/data.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/checks.smk"
include: "workflow/rules/report.smk"

# Jobs run on this machine start in a fork server that has imported torch and transformers
# once (socialnav_moe/worker.py; SOCIALNAV_NO_WORKER=1 turns it off).
from socialnav_moe import worker as W

_WORKER = []

onstart:
    if workflow.local_exec and not workflow.remote_exec and not ENV_VARS:
        _WORKER.append(W.start(PYTHON, ".snakemake/log/socialnav-worker.log"))

onsuccess:
    for proc in _WORKER:
        W.stop(proc)

onerror:
    for proc in _WORKER:
        W.stop(proc)

# Rules that run in the Snakemake process itself or only gather targets: never sent to a cluster.
localrules: all, mlflow_store, reports_all, final_model, models_without_rft, models, metrics,
    claims, table1, table2, table3, table4, table5, table6, table7, table8, table9


rule all:
    default_target: True
    input: "reports/all"
