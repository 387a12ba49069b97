# Data stage: synthetic SNEI-like set (smoke/tiny) or real SNEI (paper), then augmentation.

DATA = "results/{profile}/data"


if settings(PROFILE).synthetic:

    rule synth:
        input: ancient(STORE),
        output:
            data=directory(f"{DATA}/original"),
            pretrain=directory(f"{DATA}/pretrain"),
        params: settings=stage_params("synth"),
        log: "results/{profile}/logs/synth.log",
        threads: job_threads("synth")
        resources: **job_resources("synth")
        conda: ENV
        shell: cli("synth") + " --out {output.data} --pretrain-out {output.pretrain} 2> {log}"

else:

    rule import_snei:
        input:
            store=ancient(STORE),
            snei=snei_inputs,
        output: data=directory(f"{DATA}/original"),
        params: settings=stage_params("import-snei"),
        log: "results/{profile}/logs/import_snei.log",
        threads: job_threads("import_snei")
        resources: **job_resources("import_snei")
        conda: ENV
        shell: cli("import-snei") + " --out {output.data} 2> {log}"


rule augment:
    input:
        src=f"{DATA}/original",
        store=ancient(STORE),
    output: directory(f"{DATA}/augmented"),
    params: settings=stage_params("augment"),
    log: "results/{profile}/logs/augment.log",
    threads: job_threads("augment")
    resources: **job_resources("augment")
    conda: ENV
    shell: cli("augment") + " --src {input.src} --out {output} 2> {log}"
