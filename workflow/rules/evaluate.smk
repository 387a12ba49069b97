# Evaluation: multi-turn greedy inference on the test split and its metrics, in one job
# (`evaluate` = predict + score; one process start per model). Every MoEFT model of every
# recipe and seed is evaluated; so are the final recipe's SFT-only and alignment-only models
# (the "SFT only" and "untrained" rows beside SocialNav-MoE), and its models fed blank images.

MOE_RUN = f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}"
ALIGN = "results/{profile}/{slm}-{vision}/align"


def eval_recipe(kind):
    """The recipe slug a stage's metrics.json and MLflow run are tagged with."""
    def slug(w):
        recipe = C.Recipe.from_wildcards(w)
        if kind == "align":
            return recipe.align_eval_tag
        if kind == "sft":
            return recipe.sft_tag
        return recipe.slug + (f"/{C.BLANK_IMAGES}" if kind == "blank" else "")
    return slug


# kind: (model's stage folder, output folder, extra flags). "blank": the MoEFT model fed a constant
# grey image instead of each scene (does it use the image? issue 3), beside its own evaluation.
EVALUATIONS = {"moe": (MOE_RUN, MOE_RUN, ""), "sft": (RUN, RUN, ""), "align": (ALIGN, ALIGN, ""),
               "blank": (MOE_RUN, f"{MOE_RUN}/{C.BLANK_IMAGES}", " --blank-images")}

for _kind, (_stage, _out, _flags) in EVALUATIONS.items():
    rule:
        name: f"evaluate_{_kind}"
        input:
            model=f"{_stage}/model",
            data="results/{profile}/data/original",
            store=ancient(STORE),
        output:
            metrics=f"{_out}/metrics.json",
            predictions=f"{_out}/predictions.jsonl",
        params:
            recipe=eval_recipe(_kind),
            turns=lambda w: getattr(w, "turns", "multi"),
            seed=lambda w: getattr(w, "seed", 0),
            flags=_flags,
            settings=stage_params("evaluate"),
        log: f"{_out}/evaluate.log",
        shell: cli("evaluate") + " --model {input.model} --data {input.data} --turns {params.turns}"
               " --recipe {params.recipe} --seed {params.seed}{params.flags}"
               " --out $(dirname {output.metrics}) 2> {log}"


def stage_metrics(profile):
    """metrics.json of the final recipe's SFT-only (every seed) and alignment-only models, and
    of its models fed blank images (every seed): the report's list of them."""
    from socialnav_moe.report.inputs import Study, stage_metric_paths

    rows = stage_metric_paths(Study.of(config, profile), optional=False).values()
    return [str(p) for paths in rows for p in paths]


def metrics_targets(profile):
    """metrics.json of every recipe and each seed it runs with (``table_seeds``), and
    :func:`stage_metrics`."""
    from socialnav_moe.report.inputs import Study

    study = Study.of(config, profile)
    runs = [C.run_dir(profile, r, s) for r in C.all_recipes(config) for s in study.recipe_seeds(r)]
    return [f"{r}/metrics.json" for r in runs] + stage_metrics(profile)


rule metrics:
    input: metrics_targets(PROFILE),
