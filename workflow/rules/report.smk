# Reports: the dataset report now; later issues add every table and figure of the paper.

REPORT = "reports/{profile}"
DATASET_REPORT = [
    f"{REPORT}/figures/dataset_examples.png",
    f"{REPORT}/figures/augmentations.png",
    f"{REPORT}/tables/dataset_stats.md",
    f"{REPORT}/tables/dataset_stats.csv",
]


rule report_data:
    input:
        original="results/{profile}/data/original",
        augmented="results/{profile}/data/augmented",
    output: DATASET_REPORT,
    log: "results/{profile}/logs/report_data.log",
    shell: cli("report-data") + " --original {input.original} --augmented {input.augmented}"
           " --out reports/{wildcards.profile} 2> {log}"


rule reports_all:
    input: expand(DATASET_REPORT, profile=PROFILE),
    output: "reports/all",
    run:
        from socialnav_moe.io import atomic_path
        with atomic_path(output[0]) as tmp:
            tmp.write_text("".join(f"{p}\n" for p in input))
