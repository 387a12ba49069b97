# Shared helpers of the rules: the CLI call, the profile each output path names, and the
# settings each stage reads (its params).

import json
from pathlib import Path

from socialnav_moe import plan as P
from socialnav_moe import shipped
from socialnav_moe.cli import READS
from socialnav_moe.settings import JOB_GROUPS

# The MLflow store every job logs its run to (created once by rule mlflow_store, before any job).
STORE = "results/mlflow.db"


def _python():
    """``(variables, interpreter)`` of each stage. With ``--software-deployment-method conda``
    each rule's job runs in its environment (``envs/socialnav.yaml``): its ``python``, with the
    checkout's ``src`` on the path (the package itself is not pip-installed there). Otherwise
    the interpreter of the environment that runs Snakemake (make installs the package there),
    spelled one way: `snakemake` (python3 shebang) and `python -m snakemake` must give the same
    shell commands, or Snakemake sees changed code and reruns everything."""
    from snakemake.settings.types import DeploymentMethod

    if DeploymentMethod.CONDA in workflow.deployment_settings.deployment_method:
        return f"PYTHONPATH={Path(workflow.basedir) / 'src'} ", "python"
    env_python = Path(sys.prefix) / "bin" / "python"
    return "", str(env_python) if env_python.exists() else sys.executable


ENV_VARS, PYTHON = _python()

# The conda environment of every rule that runs a stage (used with --software-deployment-method
# conda; a local run uses the environment Snakemake runs in). Relative to the rule files.
ENV = "../../envs/socialnav.yaml"


def launcher(group):
    """How a job of ``group`` starts the package: ``python -m socialnav_moe``, or, for a
    training stage asking for several GPUs, ``accelerate launch`` with the job's accelerate
    config file and one process per GPU (``profiles.<p>.resources.<group>: {gpu, launcher}``)."""
    job = settings(PROFILE).job(group) if group in JOB_GROUPS else None
    if job is not None and job.gpu > 1:
        return (f"{PYTHON} -m accelerate.commands.launch --config_file {job.launcher}"
                f" --num_processes {job.gpu} --num_machines 1 -m socialnav_moe")
    return f"{PYTHON} -m socialnav_moe"


def cli(stage, group=None):
    """The shell prefix of one stage: its subcommand with the workflow's config and profile,
    started by :func:`launcher` (``group``: the job group, default the stage's name).

    ``exec``: the job's shell becomes the stage's process, so that a job killed from outside
    (Snakemake's own cancel, a cluster's time limit, a user's ``kill``) cannot leave an orphan
    Python process that writes its output after Snakemake has marked the job failed. Variables
    come before ``exec`` (``exec VAR=x cmd`` would look for a program named ``VAR=x``)."""
    return (f"{ENV_VARS}OMP_NUM_THREADS={{threads}} exec {launcher(group or stage)} {stage}"
            f" --config {CONFIGFILE} --profile {{wildcards.profile}}")


def settings(profile):
    """The typed settings of ``profile`` (socialnav_moe.settings)."""
    from socialnav_moe.settings import profile_settings

    return profile_settings(config, profile)


def job_threads(group):
    """A job's threads (``profiles.<profile>.resources.<group>.threads``; default 1)."""
    return settings(PROFILE).job(group).threads


def job_resources(group):
    """A job's Snakemake resources (gpu, mem_mb, runtime, cpus_per_gpu), from the config."""
    return settings(PROFILE).job(group).resources()


wildcard_constraints:
    profile="smoke|tiny|paper",


# The config each stage reads is declared once, with its subcommand (cli.py's `reads`): dotted
# paths with the job's profile and wildcards. Each rule that runs a stage passes its stage's as
# `params: settings=stage_params(stage)`, so that Snakemake's params trigger reruns a job whose
# settings changed (and, through its new output, what depends on it) and no other: a setting of
# another profile, stage or table is not in its params.
def _table_rows(w):
    """A table's ablation rows; the claims table and the whole report read every table."""
    table = dict(w.items()).get("table")
    return "ablations" if table in (None, "claims") else f"ablations.{table}"


def config_value(path):
    """The config value at a dotted path (None where a key is absent)."""
    value = config
    for key in path.split("."):
        value = value.get(key) if isinstance(value, dict) else None
    return value


def stage_params(stage):
    """A function of the wildcards: the settings ``stage`` reads, as canonical (sorted) JSON."""
    def settings_json(wildcards):
        fill = {**dict(wildcards.items()), "table_rows": _table_rows(wildcards)}
        paths = [p.format(**fill) for p in READS[stage]]
        return json.dumps({p: config_value(p) for p in paths}, sort_keys=True,
                          separators=(",", ":"))
    return settings_json


# ----------------------------------------------------------------------------- data (data.smk)
def folder_files(path):
    """Every file under a folder, as inputs: editing any file of it reruns what read it (the
    folder's own time changes only when a file is added or removed). Not a folder (a hub name
    of a checkpoint, whose files live in the hub's cache): none."""
    folder = Path(path)
    return sorted(str(f) for f in folder.rglob("*") if f.is_file()) if folder.is_dir() else []


def snei_inputs(w):
    """The user's files import-snei reads, so that editing the annotations, the test-id
    list or any image reruns the import (and what depends on it) and nothing else: every
    file under the image folder, not the folder (whose time changes only when a file is
    added or removed)."""
    snei = settings(w.profile).data.snei
    return [snei.annotations, *([snei.test_ids] if snei.test_ids else []), *folder_files(snei.images)]


# ----------------------------------------------------------------------------- training (train.smk)
def synthetic(wildcards):
    return settings(wildcards.profile).synthetic


def pretrained_lm(wildcards):
    """Whether the profile pretrains its language models (``train.pretrain_lm``, smoke/tiny)."""
    return settings(wildcards.profile).pretrain_lm is not None


def alignment_corpus(wildcards):
    """The paper profile's Step I caption file (``train.align.corpus``: LLaVA-558K's JSON, or a
    folder holding one). Its images are not listed: 558K files are too many for the DAG, and an
    edit that changes which images are read changes the caption file."""
    from socialnav_moe.train.rows import llava_corpus_file

    corpus = Path(settings(wildcards.profile).align.corpus)
    return str(llava_corpus_file(corpus)) if corpus.is_dir() else str(corpus)


def foundation_inputs(wildcards):
    """Step I's inputs. Smoke/tiny: the generated corpus, the tokenizer, the pretrained tower and,
    with ``train.pretrain_lm``, the pretrained language model. Paper: the alignment corpus file
    and every file of the local checkpoints of the recipe's language model and tower."""
    p = wildcards.profile
    if not synthetic(wildcards):
        ckpt = settings(p).model.checkpoints
        return {"corpus": alignment_corpus(wildcards),
                "checkpoints": folder_files(ckpt[wildcards.slm]) + folder_files(ckpt[wildcards.vision])}
    out = {"corpus": f"results/{p}/data/pretrain", "tower": f"results/{p}/{wildcards.vision}/pretrain_vision",
           "tokenizer": f"results/{p}/tokenizer"}
    if pretrained_lm(wildcards):
        out["lm"] = f"results/{p}/{wildcards.slm}/pretrain_lm"
    return out


def foundation_args(wildcards, input):
    if synthetic(wildcards):
        lm = f" --lm {input.lm}" if pretrained_lm(wildcards) else ""
        return f"--corpus {input.corpus} --tower {input.tower} --tokenizer {input.tokenizer}{lm}"
    return f"--corpus {input.corpus}"


# ----------------------------------------------------------------------------- the shipped foundation
# The rules whose outputs foundation/<profile>/ ships (socialnav_moe.shipped): each one's
# subcommand, its output under results/<profile>/, and the rules upstream of it (whose settings
# it depends on too).
SHIPPABLE = {
    "tokenizer": ("tokenizer", "tokenizer", ("synth", "augment")),
    "pretrain_vision": ("pretrain-vision", "{vision}/pretrain_vision", ("synth",)),
    "pretrain_lm": ("pretrain-lm", "{slm}/pretrain_lm", ("synth", "augment", "tokenizer")),
    "align": ("align", "{slm}-{vision}/align/model",
              ("synth", "augment", "tokenizer", "pretrain_vision", "pretrain_lm")),
    "check_visibility": ("check-visibility", "checks/visibility.json", ()),
    "check_stated_facts": ("check-stated-facts", "checks/stated_facts.json", ()),
}
STAGE_OF = {"synth": "synth", "augment": "augment", **{r: s for r, (s, _, _) in SHIPPABLE.items()}}


class Wildcards(dict):
    """Wildcard values as a rule's function sees them (``w.profile``, ``w.items()``)."""
    __getattr__ = dict.__getitem__


def artifact_settings(rule, w):
    """The settings an artifact of ``rule`` is built from: its own rule's params and those of
    every rule upstream of it, as the manifest stores them."""
    chain = (*SHIPPABLE[rule][2], rule)
    return shipped.canonical({r: json.loads(stage_params(STAGE_OF[r])(w)) for r in chain})


_MANIFESTS, _VERDICTS = {}, {}   # per shipped folder its manifest; per artifact: why not (None: use it)


def shipped_artifact(rule, w):
    """The shipped copy of this job's output that matches its settings (None: build it; a
    manifest that exists but does not match says why, once)."""
    if not C.shipped_foundation(config) or not synthetic(w):
        return None
    root = shipped.folder(w.profile)
    if root not in _MANIFESTS:
        _MANIFESTS[root] = shipped.load_manifest(root)
    name = SHIPPABLE[rule][1].format(**dict(w.items()))
    if (root, name) not in _VERDICTS:     # a job asks twice (input and param): hash its files once
        why = _VERDICTS[root, name] = shipped.problem(root, _MANIFESTS[root], name, artifact_settings(rule, w))
        if why is not None and _MANIFESTS[root] is not None:
            print(f"shipped foundation: {root / name} not used, built instead: {why}", file=sys.stderr)
    return root / name if _VERDICTS[root, name] is None else None


def shipped_input(rule):
    """The shipped artifact's files as inputs of the job that copies it (none: it builds)."""
    def files(w):
        art = shipped_artifact(rule, w)
        return [] if art is None else [str(f) for f in shipped.files(art)]
    return files


def shipped_arg(rule):
    """``--shipped <artifact>`` where the job copies its output from the shipped foundation."""
    def arg(w):
        art = shipped_artifact(rule, w)
        return "" if art is None else f" --shipped {art}"
    return arg


def foundation_artifacts(w):
    """Every shipped artifact of the profile: the towers, language models and Step I models of
    every recipe, the tokenizer and the data checks ({results name: {rule, settings}})."""
    recipes = C.all_recipes(config)
    jobs = [("tokenizer", {})]
    jobs += [("pretrain_vision", {"vision": v}) for v in dict.fromkeys(r.vision for r in recipes)]
    if settings(w.profile).pretrain_lm is not None:
        jobs += [("pretrain_lm", {"slm": s}) for s in dict.fromkeys(r.slm for r in recipes)]
    jobs += [("align", {"slm": s, "vision": v}) for s, v in dict.fromkeys((r.slm, r.vision) for r in recipes)]
    if settings(w.profile).checks:
        jobs += [("check_visibility", {}), ("check_stated_facts", {})]
    out = {}
    for rule, wc in jobs:
        wc = Wildcards(profile=w.profile, **wc)
        out[SHIPPABLE[rule][1].format(**wc)] = {"rule": rule, "settings": artifact_settings(rule, wc)}
    return out


def recipe_slug(w):
    """The MoEFT stage's recipe tag (the whole slug); :class:`socialnav_moe.config.Recipe`
    spells every stage's tag."""
    return C.Recipe.from_wildcards(w).slug


def moeft_init(w):
    """MoE fine-tuning starts from the RFT-enhanced model, or the SFT model without RFT."""
    run = RUN.format(**w)
    return f"{run}/model" if w.rft == "none" else f"{run}/{w.rft}/model"


def rft_args(w):
    method, reward = C.parse_rft(w.rft)
    return f"--method {method}" + (f" --reward {reward}" if reward else "")


_STUDIES = {}


def study(profile):
    """The profile's plan (plan.Study: recipes, seeds, where a run lives), built once."""
    if profile not in _STUDIES:
        _STUDIES[profile] = P.Study.of(config, profile)
    return _STUDIES[profile]


def model_targets(profile, rft_methods=None):
    """The MoEFT model folder of every recipe and each seed it runs with (optionally only some
    RFT methods)."""
    plan = study(profile)
    return [f"{plan.run(r, s)}/model" for r in plan.recipes for s in plan.recipe_seeds(r)
            if rft_methods is None or r.rft_method in rft_methods]


# ----------------------------------------------------------------------------- evaluation (evaluate.smk)
def eval_recipe(kind):
    """The recipe slug a stage's metrics.json and MLflow run are tagged with."""
    def slug(w):
        recipe = C.Recipe.from_wildcards(w)
        if kind == "align":
            return recipe.align_eval_tag
        if kind == "sft":
            return recipe.sft_tag
        return f"{recipe.slug}/{C.BLANK_IMAGES}" if kind == "blank" else recipe.slug
    return slug


def stage_metrics(profile):
    """metrics.json of the final recipe's SFT-only (every seed) and alignment-only models, and
    of its models fed blank images (every seed): the report's list of them."""
    rows = P.stage_metric_paths(study(profile), optional=False).values()
    return [str(p) for paths in rows for p in paths]


def metrics_targets(profile):
    """metrics.json of every recipe and each seed it runs with (``table_seeds``), and
    :func:`stage_metrics`."""
    plan = study(profile)
    runs = [plan.run(r, s) for r in plan.recipes for s in plan.recipe_seeds(r)]
    return [f"{r}/metrics.json" for r in runs] + stage_metrics(profile)


# ----------------------------------------------------------------------------- reports (report.smk)
def table_files(profile, table):
    return [f"reports/{profile}/tables/{table}.{ext}" for ext in TABLE_FORMATS]


def page_files(profile):
    """The page, its figures and the tables of our own (report.effects) that only the page writes."""
    own = [f for t in P.own_table_keys(C.all_recipes(config)) for f in table_files(profile, t)]
    return [f"reports/{profile}/index.html"] + [f"reports/{profile}/figures/{f}.png"
                                                for f in P.figure_names(C.final_recipe(config))] + own


def report_inputs(wildcards, tables=None):
    """The metrics (and predictions) the report reads, from plan.required_inputs."""
    out, data = f"reports/{wildcards.profile}", f"results/{wildcards.profile}/data/original"
    # a file inside the data folder (a directory output) is required as that folder
    paths = [data if str(p).startswith(f"{data}/") else str(p)
             for p in P.required_inputs(study(wildcards.profile), out, tables)]
    return list(dict.fromkeys(paths))


def optional_record(pattern):
    """The record at `pattern` (a benchmarks/results file), as a list: empty where no run left one."""
    return lambda w: [f for f in [pattern.format(profile=w.profile)] if Path(f).is_file()]
