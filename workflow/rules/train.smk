# Training: foundation stages once per profile (tokenizer, vision pretraining, language-model
# pretraining (smoke/tiny), Step I alignment), then per recipe and seed: Step II SFT -> RFT -> MoE fine-tuning (docs/architecture.md).

RUN = "results/{profile}/{slm}-{vision}/{frozen}-{turns}-{dataset}/seed{seed}/sft"

wildcard_constraints:
    slm="phi|qwen|stablelm",
    vision="siglip|clip",
    frozen="frozen|trained",
    turns="multi|single",
    dataset="original|augmented",
    seed=r"\d+",
    rft="none|dpo|(grpo|gspo)-(hard|char|ssr)",
    experts=r"\d+",
    top_k=r"\d+",


def synthetic(wildcards):
    return settings(wildcards.profile).synthetic


def pretrained_lm(wildcards):
    """Whether the profile pretrains its language models (``train.pretrain_lm``, smoke/tiny)."""
    return settings(wildcards.profile).pretrain_lm is not None


def foundation_inputs(wildcards):
    """Step I's inputs (smoke/tiny): the generated corpus, the tokenizer, the pretrained tower
    and, with ``train.pretrain_lm``, the pretrained language model. The paper profile reads the
    published checkpoints and ``train.align.corpus`` (LLaVA-558K), outside the DAG like the SNEI
    files."""
    if not synthetic(wildcards):
        return {}
    p = wildcards.profile
    out = {"corpus": f"results/{p}/data/pretrain", "tower": f"results/{p}/{wildcards.vision}/pretrain_vision",
           "tokenizer": f"results/{p}/tokenizer"}
    if pretrained_lm(wildcards):
        out["lm"] = f"results/{p}/{wildcards.slm}/pretrain_lm"
    return out


def foundation_args(wildcards, input):
    if synthetic(wildcards):
        lm = f" --lm {input.lm}" if pretrained_lm(wildcards) else ""
        return f"--corpus {input.corpus} --tower {input.tower} --tokenizer {input.tokenizer}{lm}"
    return f"--corpus {settings(wildcards.profile).align.corpus}"


def recipe_slug(w):
    """The MoEFT stage's recipe tag (the whole slug); :class:`socialnav_moe.config.Recipe`
    spells every stage's tag."""
    return C.Recipe.from_wildcards(w).slug


def moeft_init(w):
    """MoE fine-tuning starts from the RFT-enhanced model, or the SFT model without RFT."""
    run = RUN.format(**w)
    return f"{run}/model" if w.rft == "none" else f"{run}/{w.rft}/model"


rule mlflow_store:
    output: STORE,
    run:
        from pathlib import Path
        from socialnav_moe import tracking
        tracking.init_store(list(config["profiles"]))
        Path(output[0]).touch()  # with MLFLOW_TRACKING_URI (a server) this file is only a marker


rule tokenizer:
    input:
        data=f"{DATA}/augmented",
        corpus=f"{DATA}/pretrain",
        store=ancient(STORE),
    output: directory("results/{profile}/tokenizer"),
    params: settings=stage_params("tokenizer"),
    log: "results/{profile}/logs/tokenizer.log",
    shell: cli("tokenizer") + " --data {input.data} --corpus {input.corpus} --out {output} 2> {log}"


rule pretrain_vision:
    input:
        corpus=f"{DATA}/pretrain",
        data=f"{DATA}/original",
        store=ancient(STORE),
    output: directory("results/{profile}/{vision}/pretrain_vision"),
    params: settings=stage_params("pretrain-vision"),
    log: "results/{profile}/logs/pretrain_vision-{vision}.log",
    shell: cli("pretrain-vision") + " --vision {wildcards.vision} --corpus {input.corpus}"
           " --data {input.data} --out {output} 2> {log}"


rule pretrain_lm:
    input:
        corpus=f"{DATA}/pretrain",
        tokenizer="results/{profile}/tokenizer",
        store=ancient(STORE),
    output: directory("results/{profile}/{slm}/pretrain_lm"),
    params: settings=stage_params("pretrain-lm"),
    log: "results/{profile}/logs/pretrain_lm-{slm}.log",
    shell: cli("pretrain-lm") + " --slm {wildcards.slm} --tokenizer {input.tokenizer}"
           " --corpus {input.corpus} --out {output} 2> {log}"


rule align:
    input:
        unpack(foundation_inputs),
        store=ancient(STORE),
    output: directory("results/{profile}/{slm}-{vision}/align/model"),
    params:
        foundation=foundation_args,
        settings=stage_params("align"),
    log: "results/{profile}/logs/align-{slm}-{vision}.log",
    shell: cli("align") + " --slm {wildcards.slm} --vision {wildcards.vision} {params.foundation}"
           " --out {output} 2> {log}"


rule sft:
    input:
        init="results/{profile}/{slm}-{vision}/align/model",
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output: directory(f"{RUN}/model"),
    params:
        frozen=lambda w: str(w.frozen == "frozen").lower(),
        recipe=lambda w: C.Recipe.from_wildcards(w).sft_tag,
        settings=stage_params("sft"),
    log: f"{RUN}/sft.log",
    shell: cli("sft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " --vision-frozen {params.frozen} --seed {wildcards.seed} --recipe {params.recipe}"
           " --out {output} 2> {log}"


def rft_args(w):
    method, reward = C.parse_rft(w.rft)
    return f"--method {method}" + (f" --reward {reward}" if reward else "")


rule rft:
    input:
        init=f"{RUN}/model",
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output:
        model=directory(f"{RUN}/{{rft}}/model"),
        summary=f"{RUN}/{{rft}}/rft.json",
    wildcard_constraints: rft="dpo|(grpo|gspo)-(hard|char|ssr)",
    params:
        method=rft_args,
        frozen=lambda w: str(w.frozen == "frozen").lower(),
        recipe=lambda w: C.Recipe.from_wildcards(w).rft_tag,
        settings=stage_params("rft"),
    log: f"{RUN}/{{rft}}/rft.log",
    shell: cli("rft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " {params.method} --vision-frozen {params.frozen} --seed {wildcards.seed}"
           " --recipe {params.recipe} --out $(dirname {output.model}) 2> {log}"


rule moeft:
    input:
        init=moeft_init,
        data=f"{DATA}/{{dataset}}",
        store=ancient(STORE),
    output: directory(f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}/model"),
    params:
        recipe=recipe_slug,
        settings=stage_params("moeft"),
    log: f"{RUN}/{{rft}}/moe-e{{experts}}k{{top_k}}/moeft.log",
    shell: cli("moeft") + " --init {input.init} --data {input.data} --turns {wildcards.turns}"
           " --experts {wildcards.experts} --top-k {wildcards.top_k} --seed {wildcards.seed}"
           " --recipe {params.recipe} --out {output} 2> {log}"


def model_targets(profile, rft_methods=None):
    """The MoEFT model folder of every recipe and each seed it runs with (optionally only some
    RFT methods)."""
    from socialnav_moe.report.inputs import Study

    study = Study.of(config, profile)
    return [f"{C.run_dir(profile, r, s)}/model" for r in C.all_recipes(config)
            for s in study.recipe_seeds(r)
            if rft_methods is None or r.rft_method in rft_methods]


rule final_model:
    input: [f"{C.run_dir(PROFILE, C.final_recipe(config), s)}/model" for s in settings(PROFILE).seeds],


rule models_without_rft:
    input: model_targets(PROFILE, rft_methods={"none"}),


rule models:
    input: model_targets(PROFILE),
