#!/usr/bin/env bash
# Self-test of the SLURM profile (profiles/slurm) on one Debian machine, as root:
#   bash profiles/slurm/selftest.sh
# 1. stands up a one-node Slurm (munged, slurmctld, slurmd; no accounting), all of its state
#    under $WORK; 2. runs the smoke profile's Table I chain (socialnav_moe.checkout's
#    SMOKE_TARGETS) through the SLURM executor in a fresh copy of the workflow, the profile's
#    placeholders filled there (cpu / gpu partitions, no account); 3. checks that Snakemake
#    exits 0, that every Slurm job it submitted ended COMPLETED with exit code 0 and that the
#    targets are up to date; 4. runs the same targets locally in a second copy and compares the
#    tables; 5. writes $RESULT (JSON) and exits non-zero if a check fails. The daemons are
#    stopped on exit. Environment: WORK (work folder; default a new temporary one, removed
#    after a passing run unless KEEP_WORK=1), RESULT, VENV, TIMEOUT (seconds for the whole test),
#    SLURMCTLD_PORT / SLURMD_PORT, INIT_STATUS_SECONDS (the plugin's first status check).
set -euo pipefail
SCRIPT_T0=$(date +%s.%N)

REPO=${REPO:-$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}
VENV=${VENV:-$REPO/.venv}
RESULT=${RESULT:-$REPO/benchmarks/results/slurm_selftest.json}
TIMEOUT=${TIMEOUT:-2700}           # seconds for the whole test; each Snakemake run gets what is left
CTLD_PORT=${SLURMCTLD_PORT:-6817}
SLURMD_PORT=${SLURMD_PORT:-6818}
# The plugin waits this long before its first status check of a job and adds 10 s per check
# that finds nothing finished (default 40 s: a 17-job chain run 2 at a time then spends most of
# its time waiting). Must stay under MinJobAge / 3 for the squeue status command.
INIT_STATUS_SECONDS=${INIT_STATUS_SECONDS:-10}
if [[ -z ${WORK:-} ]]; then
    WORK=$(mktemp -d /tmp/slurm-selftest.XXXXXX)
    OWN_WORK=1
else
    mkdir -p "$WORK"
    OWN_WORK=0
fi
WORK=$(cd "$WORK" && pwd)
chmod 755 "$WORK"        # munged wants every folder above its socket searchable by all

log() { printf '[selftest %s] %s\n' "$(date +%H:%M:%S)" "$*" >&2; }
die() { log "FAILED: $*"; exit 1; }
time_left() {      # seconds of $TIMEOUT left; dies when under a minute
    local left
    left=$("$PY" -c "import time; print(int($TIMEOUT - (time.time() - $SCRIPT_T0)))")
    (( left >= 60 )) || die "time limit TIMEOUT=$TIMEOUT s reached"
    echo "$left"
}

[[ $(id -u) -eq 0 ]] || die "run as root (it installs packages and starts the Slurm daemons)"
[[ -x $VENV/bin/snakemake ]] || die "no snakemake in $VENV"
PY=$VENV/bin/python

# ---------------------------------------------------------------------------------- packages
installed() { [[ $(dpkg-query -W -f='${Status}' "$1" 2>/dev/null || true) == "install ok installed" ]]; }
if ! installed slurm-wlm || ! installed munge; then
    log "installing slurm-wlm and munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
else
    log "slurm-wlm and munge already installed"
fi

# ----------------------------------------------------------------------- daemons: config, start
M=$WORK/munge S=$WORK/slurm
mkdir -p "$M"/{etc,run,log,lib} "$S"/{state,spool,log,jobs}
chmod 755 "$M" "$M/run"
chmod 700 "$M/etc" "$M/lib" "$M/log"
if [[ ! -s $M/etc/munge.key ]]; then
    dd if=/dev/urandom of="$M/etc/munge.key" bs=1024 count=1 status=none
fi
chmod 400 "$M/etc/munge.key"
SOCK=$M/run/munge.socket.2

port_in_use() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
for p in "$CTLD_PORT" "$SLURMD_PORT"; do
    if port_in_use "$p"; then die "port $p is in use (another Slurm?); set SLURMCTLD_PORT / SLURMD_PORT"; fi
done

HOST=$(hostname -s)
NCPU=$(nproc)
MEM_TOTAL=$(free -m | awk '/^Mem:/ {print $2}')
REAL_MEM=$(( MEM_TOTAL - MEM_TOTAL / 20 - 256 ))    # slurmd drains a node that has less than this
export SLURM_CONF=$S/slurm.conf
cat > "$SLURM_CONF" <<EOF
# written by profiles/slurm/selftest.sh: a one-node cluster, no accounting
ClusterName=selftest
SlurmctldHost=$HOST(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCK
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
StateSaveLocation=$S/state
SlurmdSpoolDir=$S/spool
SlurmctldPidFile=$S/slurmctld.pid
SlurmdPidFile=$S/slurmd.pid
SlurmctldLogFile=$S/log/slurmctld.log
SlurmdLogFile=$S/log/slurmd.log
MailProg=/bin/true
# no cgroups in a container: plain process tracking, no task affinity
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
# finished jobs stay visible to squeue / scontrol this long (the plugin's squeue status needs >= 120)
MinJobAge=300
ReturnToService=2
SlurmdTimeout=300
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$NCPU RealMemory=$REAL_MEM State=UNKNOWN
PartitionName=cpu Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
PartitionName=gpu Nodes=$HOST MaxTime=INFINITE State=UP
EOF


ETC_CONF=/etc/slurm/slurm.conf ETC_LINKED=0 POLLER_PID=
cleanup() {
    local rc=$?
    set +e
    [[ -n $POLLER_PID ]] && kill "$POLLER_PID" 2>/dev/null && wait "$POLLER_PID" 2>/dev/null
    if [[ -f $S/slurmctld.pid ]] && kill -0 "$(cat "$S/slurmctld.pid")" 2>/dev/null; then
        scancel --full --user=root 2>/dev/null   # this cluster's jobs only (SLURM_CONF)
        sleep 2
    fi
    local f pid
    for f in "$S/slurmd.pid" "$S/slurmctld.pid" "$M/run/munged.pid"; do
        [[ -f $f ]] || continue
        pid=$(cat "$f")
        if kill -0 "$pid" 2>/dev/null; then
            kill "$pid"
            for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
            kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
        fi
        rm -f "$f"
    done
    [[ $ETC_LINKED -eq 1 && -L $ETC_CONF ]] && rm -f "$ETC_CONF"
    log "daemons stopped"
    if [[ $rc -eq 0 && $OWN_WORK -eq 1 && ${KEEP_WORK:-0} != 1 ]]; then
        rm -rf "$WORK"
    else
        log "work folder kept: $WORK"
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# The clients find the cluster through SLURM_CONF, but the jobstep plugin drops every SLURM_*
# variable but the job's identity before its `srun` inside the job: that srun reads the default
# /etc/slurm/slurm.conf, as on a real site. A link to this one there while the test runs (only
# where there is none, or one a killed earlier self-test left); removed on exit.
if [[ -e $ETC_CONF || -L $ETC_CONF ]]; then
    if [[ -L $ETC_CONF && $(readlink "$ETC_CONF") == */slurm-selftest*/slurm/slurm.conf* ]] \
       || [[ -L $ETC_CONF && ! -e $ETC_CONF ]]; then
        rm -f "$ETC_CONF"           # left by an earlier self-test that was killed
    else
        die "$ETC_CONF exists: this machine has a Slurm configured already; not touching it"
    fi
fi
mkdir -p /etc/slurm
ln -s "$SLURM_CONF" "$ETC_CONF"
ETC_LINKED=1

log "work folder $WORK; node $HOST, $NCPU CPUs, RealMemory=$REAL_MEM MB"
munged --key-file="$M/etc/munge.key" --socket="$SOCK" --pid-file="$M/run/munged.pid" \
       --log-file="$M/log/munged.log" --seed-file="$M/lib/munged.seed"
munge -S "$SOCK" -n | unmunge -S "$SOCK" >/dev/null || die "munge does not work ($M/log/munged.log)"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
state=
for _ in $(seq 60); do
    state=$(sinfo -h -N -n "$HOST" -o '%T' 2>/dev/null | sort -u | tr '\n' ' ')
    [[ $state == "idle " ]] && break
    sleep 1
done
[[ $state == "idle " ]] || die "node not idle after 60 s (sinfo: '$state'; logs in $S/log)"
SLURM_VERSION=$(sinfo --version)
log "$SLURM_VERSION up: $(sinfo -h -o '%P %a %D %T' | tr '\n' ';')"

# ----------------------------------------------------------------------------- workflow copies
export PATH=$VENV/bin:$PATH           # the sbatch'ed jobs (same host) find the same python
unset MLFLOW_TRACKING_URI             # the jobs log to the copy's own results/mlflow.db
PLUGIN_VERSION=$("$PY" -c 'import importlib.metadata as m; print(m.version("snakemake-executor-plugin-slurm"))')
mapfile -t TARGETS < <("$PY" -c 'from socialnav_moe.checkout import SMOKE_TARGETS; print("\n".join(SMOKE_TARGETS))')
[[ ${#TARGETS[@]} -gt 0 ]] || die "no SMOKE_TARGETS read from socialnav_moe.checkout"
log "targets: ${TARGETS[*]}"

# Each copy runs its own src/ (PYTHONPATH before the editable install's $REPO/src), so that
# an edit of the repository during the test changes neither run.
copy_repo() {    # the tracked files, as they are in the working tree
    mkdir -p "$1"
    git -C "$REPO" ls-files -z | (cd "$REPO" && tar --null --ignore-failed-read -T - -cf - 2>/dev/null) \
        | tar -xf - -C "$1"
}
SLURM_TREE=$WORK/slurm-tree LOCAL_TREE=$WORK/local-tree
rm -rf "$SLURM_TREE" "$LOCAL_TREE"
REPO_COMMIT=$(git -C "$REPO" rev-parse HEAD)
REPO_DIRTY=$(git -C "$REPO" --no-optional-locks status --porcelain --untracked-files=no | wc -l)
copy_repo "$SLURM_TREE"
copy_repo "$LOCAL_TREE"
# this site's partitions, and no account (a site without accounts refuses -A)
sed -i -e 's/<cpu-partition>/cpu/g' -e 's/<gpu-partition>/gpu/g' -e '/^[[:space:]]*slurm_account:/d' \
    "$SLURM_TREE/profiles/slurm/config.yaml"
if grep -Eq '<(cpu-partition|gpu-partition|account)>' "$SLURM_TREE/profiles/slurm/config.yaml"; then
    die "placeholders left in the copy's profiles/slurm/config.yaml"
fi

# ------------------------------------------------------------------------------ run via SLURM
# Without accounting the plugin's default status command (sacct) sees no job and loops forever
# on "No active jobs": --slurm-status-command squeue (needs MinJobAge >= 120 s).
SLURM_ARGS=(--workflow-profile profiles/slurm --jobs 2 --slurm-status-command squeue
            --slurm-init-seconds-before-status-checks "$INIT_STATUS_SECONDS" --verbose)
# Every job's state as Slurm reports it, while it is kept (MinJobAge): one `scontrol show job`
# line per job, overwritten at each poll; the last one holds its final state and exit code.
poll_jobs() {
    while sleep 10; do
        for id in $(squeue -h --states=all -o '%i' 2>/dev/null); do
            scontrol -o show job "$id" > "$S/jobs/$id.tmp" 2>/dev/null && mv "$S/jobs/$id.tmp" "$S/jobs/$id"
        done
    done
}
poll_jobs & POLLER_PID=$!

log "snakemake ${SLURM_ARGS[*]} --config profile=smoke -- ${TARGETS[*]}  (log: $WORK/slurm-run.log)"
LIMIT=$(time_left)
t0=$(date +%s.%N)
set +e
(cd "$SLURM_TREE" && PYTHONPATH=$SLURM_TREE/src timeout "$LIMIT" snakemake "${SLURM_ARGS[@]}" --config profile=smoke -- "${TARGETS[@]}") \
    > "$WORK/slurm-run.log" 2>&1
SLURM_RC=$?
set -e
SLURM_WALL=$("$PY" -c "import time; print(round(time.time() - $t0, 1))")
log "SLURM run: exit $SLURM_RC in $SLURM_WALL s"
sleep 12                                   # one more poll after the last job ended
kill "$POLLER_PID" 2>/dev/null; wait "$POLLER_PID" 2>/dev/null || true; POLLER_PID=
for f in "$S"/jobs/*; do                   # a last look at what is still kept
    [[ $f == *.tmp ]] && continue
    scontrol -o show job "$(basename "$f")" > "$f.tmp" 2>/dev/null && mv "$f.tmp" "$f" || rm -f "$f.tmp"
done
# expected outputs up to date (nothing left to do for the targets)
(cd "$SLURM_TREE" && PYTHONPATH=$SLURM_TREE/src snakemake --cores 1 --dry-run --config profile=smoke -- "${TARGETS[@]}") \
    > "$WORK/slurm-dryrun.log" 2>&1 || true

# ------------------------------------------------------------------------------- run locally
log "snakemake --cores 2 --config profile=smoke -- ${TARGETS[*]}  (log: $WORK/local-run.log)"
LIMIT=$(time_left)
t0=$(date +%s.%N)
set +e
(cd "$LOCAL_TREE" && PYTHONPATH=$LOCAL_TREE/src timeout "$LIMIT" snakemake --cores 2 --config profile=smoke -- "${TARGETS[@]}") \
    > "$WORK/local-run.log" 2>&1
LOCAL_RC=$?
set -e
LOCAL_WALL=$("$PY" -c "import time; print(round(time.time() - $t0, 1))")
log "local run: exit $LOCAL_RC in $LOCAL_WALL s"

# --------------------------------------------------------------------------- checks, result
mkdir -p "$(dirname "$RESULT")"
export SCRIPT_T0 REPO_COMMIT REPO_DIRTY WORK S SLURM_TREE LOCAL_TREE RESULT SLURM_RC LOCAL_RC SLURM_WALL LOCAL_WALL SLURM_VERSION \
       PLUGIN_VERSION HOST NCPU REAL_MEM
export TARGETS_JSON; TARGETS_JSON=$("$PY" -c 'import json, sys; print(json.dumps(sys.argv[1:]))' "${TARGETS[@]}")
"$PY" - <<'PYEOF'
import csv
import datetime
import io
import json
import os
import re
import time
from pathlib import Path

env = os.environ
work, jobs_dir = Path(env["WORK"]), Path(env["S"]) / "jobs"
slurm_tree, local_tree = Path(env["SLURM_TREE"]), Path(env["LOCAL_TREE"])
targets = json.loads(env["TARGETS_JSON"])
slurm_log = (work / "slurm-run.log").read_text(errors="replace")
checks, problems = {}, []


def check(name, ok, why=""):
    checks[name] = bool(ok)
    if not ok:
        problems.append(f"{name}: {why}" if why else name)


# Snakemake itself
check("slurm_run_exit_0", env["SLURM_RC"] == "0", f"exit {env['SLURM_RC']} (work/slurm-run.log)")
check("local_run_exit_0", env["LOCAL_RC"] == "0", f"exit {env['LOCAL_RC']} (work/local-run.log)")
errors = re.findall(r"^Error in rule (\S+?):", slurm_log, re.M)
check("slurm_run_no_failed_job", not errors, f"failed rules {errors}")
m = re.search(r"^(\d+) of (\d+) steps \(100%\) done", slurm_log, re.M)
steps = [int(m.group(1)), int(m.group(2))] if m else None
check("slurm_run_all_steps_done", m is not None, "no '100% done' line")

# Slurm: every submitted job ended COMPLETED, exit code 0
submitted = re.findall(r"Job (\d+) has been submitted with SLURM jobid (\d+)", slurm_log)
slurm_ids = [sid for _, sid in submitted]
states = {}
for sid in slurm_ids:
    f = jobs_dir / sid
    line = f.read_text() if f.exists() else ""
    st = re.search(r"\bJobState=(\S+)", line)
    ec = re.search(r"\bExitCode=(\S+)", line)
    states[sid] = {"state": st.group(1) if st else "UNSEEN", "exit_code": ec.group(1) if ec else None}
not_completed = {k: v for k, v in states.items() if v["state"] != "COMPLETED" or v["exit_code"] != "0:0"}
check("slurm_jobs_submitted", len(slurm_ids) > 0, "no 'has been submitted with SLURM jobid' line")
check("slurm_jobs_all_completed", slurm_ids and not not_completed, f"{not_completed}")
n_local_rule_jobs = None
if steps:
    n_local_rule_jobs = steps[1] - len(set(slurm_ids))
check("slurm_jobs_unique", len(set(slurm_ids)) == len(slurm_ids), "a Slurm job id reported twice")

# one job's sbatch options: the plugin's 'sbatch call' (verbose), its command (--wrap) cut off
calls = re.findall(r"^sbatch call: (.*)$", slurm_log, re.M)
sbatch_options = re.split(r"\s--wrap[= ]", calls[0])[0] if calls else None
scontrol_job = None
if slurm_ids and (jobs_dir / slurm_ids[0]).exists():
    keep = ("JobId", "JobName", "Partition", "NumNodes", "NumCPUs", "NumTasks", "CPUs/Task",
            "MinMemoryNode", "MinMemoryCPU", "TimeLimit", "TRES", "WorkDir", "StdOut", "JobState", "ExitCode")
    fields = dict(kv.split("=", 1) for kv in (jobs_dir / slurm_ids[0]).read_text().split() if "=" in kv)
    scontrol_job = {k: fields[k] for k in keep if k in fields}
check("sbatch_call_seen", sbatch_options is not None, "no 'sbatch call:' line in the verbose log")

# the targets exist in the SLURM tree and nothing is left to do there
dry = (work / "slurm-dryrun.log").read_text(errors="replace")
check("slurm_targets_exist", all((slurm_tree / t).exists() or t == "table1" for t in targets),
      "a target file is missing")
check("slurm_tree_up_to_date", "Nothing to be done" in dry, "dry run has jobs left (work/slurm-dryrun.log)")

# the tables: equal between the two runs, except the timing columns.
# Two local runs of the smoke chain differ only in these columns (measured speeds):
#   table1_efficiency.csv: fps_mean, fps_batched_mean (and their CI columns, empty with 1 seed)
#   table1_efficiency.md:  "FPS (ours)", "Throughput (frames/s, batched)" (the bold marking of
#                          the fastest row moves with them)
# The .tex files repeat the .md tables (same columns) and are not compared.
TIMING = {
    "table1_efficiency.csv": {"fps_mean", "fps_ci_low", "fps_ci_high",
                              "fps_batched_mean", "fps_batched_ci_low", "fps_batched_ci_high"},
    "table1_efficiency.md": {"FPS (ours)", "Throughput (frames/s, batched)"},
}


def csv_rows(path, drop):
    rows = list(csv.reader(io.StringIO(path.read_text())))
    keep = [i for i, h in enumerate(rows[0]) if h not in drop] if rows else []
    return [[r[i] if i < len(r) else None for i in keep] for r in rows]


def md_lines(path, drop):
    """The file's lines; in each pipe table, the columns named in ``drop`` left out."""
    out, drop_idx = [], set()
    for line in path.read_text().splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not re.fullmatch(r"[\s|:\-]*", line) and not drop_idx and any(c in drop for c in cells):
                drop_idx = {i for i, c in enumerate(cells) if c in drop}
            out.append("|".join(c for i, c in enumerate(cells) if i not in drop_idx))
        else:
            drop_idx = set()
            out.append(line)
    return out


tables = {}
tdir_s, tdir_l = slurm_tree / "reports/smoke/tables", local_tree / "reports/smoke/tables"
names = sorted({p.name for d in (tdir_s, tdir_l) if d.is_dir() for p in d.iterdir()
                if p.suffix in (".md", ".csv")})
for name in names:
    a, b = tdir_s / name, tdir_l / name
    if not (a.exists() and b.exists()):
        tables[name] = {"equal": False, "why": "missing in the " + ("SLURM" if not a.exists() else "local") + " run"}
        continue
    drop = TIMING.get(name, set())
    read = csv_rows if name.endswith(".csv") else md_lines
    ra, rb = read(a, drop), read(b, drop)
    entry = {"equal": ra == rb, "excluded_columns": sorted(drop)}
    if ra != rb:
        entry["first_difference"] = next(([x, y] for x, y in zip(ra, rb) if x != y), "length")
    tables[name] = entry
check("tables_found", len(names) > 0, "no .md/.csv under reports/smoke/tables")
check("tables_equal", names and all(t["equal"] for t in tables.values()),
      f"differ: {[n for n, t in tables.items() if not t['equal']]}")

ok = not problems
result = {
    "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    "host": {"name": env["HOST"], "cpus": int(env["NCPU"]), "real_memory_mb": int(env["REAL_MEM"])},
    "repo": {"commit": env["REPO_COMMIT"], "modified_tracked_files": int(env["REPO_DIRTY"]),
             "copied": "git ls-files, working-tree versions"},
    "slurm_version": env["SLURM_VERSION"],
    "plugin_version": env["PLUGIN_VERSION"],
    "status_command_option": "--slurm-status-command squeue",
    "targets": targets,
    "snakemake_steps": steps,
    "slurm_jobs_submitted": len(slurm_ids),
    "local_rule_jobs": n_local_rule_jobs,
    "slurm_jobs_all_completed": checks["slurm_jobs_all_completed"],
    "slurm_job_states": states,
    "wall_seconds": {"slurm_run": float(env["SLURM_WALL"]), "local_run": float(env["LOCAL_WALL"]),
                     "script_so_far": round(time.time() - float(env["SCRIPT_T0"]), 1)},
    "tables": tables,
    "tables_equal": checks["tables_equal"],
    "sbatch_options_one_job": sbatch_options,
    "scontrol_one_job": scontrol_job,
    "checks": checks,
    "problems": problems,
    "ok": ok,
}
Path(env["RESULT"]).write_text(json.dumps(result, indent=2) + "\n")
print(json.dumps({k: result[k] for k in ("slurm_jobs_submitted", "wall_seconds", "tables_equal", "ok")}))
if problems:
    print("problems:", *problems, sep="\n  ")
raise SystemExit(0 if ok else 1)
PYEOF
log "result: $RESULT"
