# Evaluation: multi-turn greedy inference on the test split and its metrics, in one job
# (`evaluate` = predict + score; one process start per model). Every MoEFT model of every
# recipe and seed is evaluated; so are the final recipe's SFT-only and alignment-only models
# (the "SFT only" and "untrained" rows beside SocialNav-MoE).

MOE_RUN = f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}"
ALIGN = "results/{profile}/{slm}-{vision}/align"


def eval_recipe(kind):
    """The recipe slug a stage's metrics.json and MLflow run are tagged with."""
    def slug(w):
        if kind == "align":
            return f"{w.slm}-{w.vision}/align"
        sft = f"{w.slm}-{w.vision}/{w.frozen}-{w.turns}-{w.dataset}"
        return sft if kind == "sft" else recipe_slug(w)
    return slug


for _kind, _stage in {"moe": MOE_RUN, "sft": RUN, "align": ALIGN}.items():
    rule:
        name: f"evaluate_{_kind}"
        input:
            model=f"{_stage}/model",
            data="results/{profile}/data/original",
            store=ancient(STORE),
        output:
            metrics=f"{_stage}/metrics.json",
            predictions=f"{_stage}/predictions.jsonl",
        params:
            recipe=eval_recipe(_kind),
            turns=lambda w: getattr(w, "turns", "multi"),
            seed=lambda w: getattr(w, "seed", 0),
        log: f"{_stage}/evaluate.log",
        shell: cli("evaluate") + " --model {input.model} --data {input.data} --turns {params.turns}"
               " --recipe {params.recipe} --seed {params.seed} --out $(dirname {output.metrics})"
               " 2> {log}"


def stage_metrics(profile):
    """metrics.json of the final recipe's SFT-only (every seed) and alignment-only models."""
    final = C.final_recipe(config)
    runs = [C.run_dir(profile, final, s).parent.parent for s in settings(profile)["seeds"]]
    runs.append(C.results_root(profile) / final.backbone / "align")
    return [f"{r}/metrics.json" for r in runs]


def metrics_targets(profile):
    """metrics.json of every recipe and seed, and :func:`stage_metrics`."""
    runs = [C.run_dir(profile, r, s) for r in C.all_recipes(config)
            for s in settings(profile)["seeds"]]
    return [f"{r}/metrics.json" for r in runs] + stage_metrics(profile)


rule metrics:
    input: metrics_targets(PROFILE),
