# The data checks of a synthetic set (profiles.<p>.checks): can a small probe read each fact the
# planner reads from the pixels, and do the stated answers decide the label? The dataset report
# shows both. They generate their own scenes from the data settings, so they need no other job.

CHECKS = "results/{profile}/checks"
CHECK_NAMES = ("visibility", "stated_facts")


rule check_visibility:
    input:
        store=ancient(STORE),
        shipped=shipped_input("check_visibility"),
    output: f"{CHECKS}/visibility.json",
    params:
        settings=stage_params("check-visibility"),
        shipped=shipped_arg("check_visibility"),
    log: "results/{profile}/logs/check_visibility.log",
    threads: job_threads("checks")
    resources: **job_resources("checks")
    conda: ENV
    shell: cli("check-visibility", "checks") + "{params.shipped} --out {output} 2> {log}"


rule check_stated_facts:
    input:
        store=ancient(STORE),
        shipped=shipped_input("check_stated_facts"),
    output: f"{CHECKS}/stated_facts.json",
    params:
        settings=stage_params("check-stated-facts"),
        shipped=shipped_arg("check_stated_facts"),
    log: "results/{profile}/logs/check_stated_facts.log",
    threads: job_threads("checks")
    resources: **job_resources("checks")
    conda: ENV
    shell: cli("check-stated-facts", "checks") + "{params.shipped} --out {output} 2> {log}"
