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
        shell: cli("synth") + " --out {output.data} --pretrain-out {output.pretrain} 2> {log}"

else:

    def snei_inputs(w):
        """The user's files import-snei reads, so that editing the annotations, the test-id
        list or any image reruns the import (and what depends on it) and nothing else: every
        file under the image folder, not the folder (whose time changes only when a file is
        added or removed)."""
        snei = settings(w.profile).data.snei
        images = Path(snei.images)
        files = sorted(str(p) for p in images.rglob("*") if p.is_file()) if images.is_dir() else []
        return [snei.annotations, *([snei.test_ids] if snei.test_ids else []), *files]

    rule import_snei:
        input:
            store=ancient(STORE),
            snei=snei_inputs,
        output: data=directory(f"{DATA}/original"),
        params: settings=stage_params("import-snei"),
        log: "results/{profile}/logs/import_snei.log",
        shell: cli("import-snei") + " --out {output.data} 2> {log}"


rule augment:
    input:
        src=f"{DATA}/original",
        store=ancient(STORE),
    output: directory(f"{DATA}/augmented"),
    params: settings=stage_params("augment"),
    log: "results/{profile}/logs/augment.log",
    shell: cli("augment") + " --src {input.src} --out {output} 2> {log}"
