# Reports: the dataset report, one rule per paper table, the claims, the figures and the page,
# then reports/all listing every artifact.  `snakemake --cores 2 table4` builds Table IV alone.

REPORT = "reports/{profile}"
DATASET_REPORT = [
    f"{REPORT}/figures/dataset_examples.png",
    f"{REPORT}/figures/augmentations.png",
    f"{REPORT}/tables/dataset_stats.md",
    f"{REPORT}/tables/dataset_stats.csv",
]
# The data checks of a synthetic set (checks.smk), shown in the dataset statistics where the
# profile has a `checks` block.
DATA_CHECKS = [f"{CHECKS}/{name}.json" for name in CHECK_NAMES] if settings(PROFILE).checks else []
TABLES = list(C.table_recipes(config)) + ["claims"]
# The tables that list the final recipe's earlier stages and its blank-image models beside their
# recipes, and the claims, which read every table.
STAGE_ROW_TABLES = (*P.STAGE_ROW_TABLES, "claims")
TABLE_FORMATS = ("md", "csv", "tex")


rule report_data:
    input:
        original="results/{profile}/data/original",
        augmented="results/{profile}/data/augmented",
        checks=DATA_CHECKS,
        store=ancient(STORE),
    output: DATASET_REPORT,
    params: settings=stage_params("report-data"),
    log: "results/{profile}/logs/report_data.log",
    threads: job_threads("report")
    resources: **job_resources("report")
    conda: ENV
    shell: cli("report-data") + " --original {input.original} --augmented {input.augmented}"
           + (" --checks {input.checks}" if DATA_CHECKS else "") + " --out reports/{wildcards.profile} 2> {log}"


rule report_table:
    input:
        runs=lambda w: report_inputs(w, [w.table]),
        stages=lambda w: stage_metrics(w.profile) if w.table in STAGE_ROW_TABLES else [],
        store=ancient(STORE),
    output: [f"{REPORT}/tables/{{table}}.{ext}" for ext in TABLE_FORMATS],
    wildcard_constraints: table="|".join(TABLES),
    params: settings=stage_params("report"),
    log: "results/{profile}/logs/report_table-{table}.log",
    threads: job_threads("report")
    resources: **job_resources("report")
    conda: ENV
    shell: cli("report") + " --out reports/{wildcards.profile} --tables {wildcards.table} 2> {log}"


rule report_page:
    input:
        runs=report_inputs,
        stages=lambda w: stage_metrics(w.profile),
        tables=lambda w: [f for t in TABLES for f in table_files(w.profile, t)],
        store=ancient(STORE),
    output: page_files("{profile}"),
    params: settings=stage_params("report"),
    log: "results/{profile}/logs/report.log",
    threads: job_threads("report")
    resources: **job_resources("report")
    conda: ENV
    shell: cli("report") + " --out reports/{wildcards.profile} 2> {log}"


# The DAG's own record (benchmarks/dag_bench.py), where a run left one: the summary's time section;
# and that of the foundation built from scratch (`make foundation`: dag_bench.py --foundation).
DAG_RECORD = "benchmarks/results/dag_{profile}.json"
FOUNDATION_RECORD = "benchmarks/results/foundation_{profile}.json"


rule report_summary:
    input:
        tables=[f"{REPORT}/tables/{P.LEARNING_TABLE}.csv", f"{REPORT}/tables/{P.CLAIMS}.csv"],
        dag=optional_record(DAG_RECORD),
        foundation=optional_record(FOUNDATION_RECORD),
    output: f"{REPORT}/summary.md",
    params:
        dag=lambda w, input: f" --dag {input.dag}" if input.dag else "",
        foundation=lambda w, input: f" --foundation {input.foundation}" if input.foundation else "",
    log: "results/{profile}/logs/report_summary.log",
    threads: job_threads("report")
    resources: **job_resources("report")
    conda: ENV
    shell: cli("report-summary", "report") + " --out reports/{wildcards.profile}{params.dag}{params.foundation} 2> {log}"


# One target per paper table: `snakemake --cores 2 table4` (or its output path).
for _table in C.table_recipes(config):
    rule:
        name: _table.split("_")[0]
        input: table_files(PROFILE, _table)


rule claims:
    input: table_files(PROFILE, "claims"),


rule reports_all:
    input:
        dataset=expand(DATASET_REPORT, profile=PROFILE),
        tables=[f for t in TABLES for f in table_files(PROFILE, t)],
        page=page_files(PROFILE),
        summary=f"reports/{PROFILE}/summary.md",
    output: "reports/all",
    log: f"results/{PROFILE}/logs/reports_all.log",
    run:
        from socialnav_moe.io import atomic_path
        with atomic_path(output[0]) as tmp:
            tmp.write_text("".join(f"{p}\n" for p in input))
