#!/usr/bin/env bash
# Continue issue 11's long runs in the background, in the order given, from a snapshot of the current commit.
#
#   bash results/validation/continue.sh base drag_paper_link      # then, once the start-up rule is committed:
#   bash results/validation/continue.sh study                      # ... and after the study:  validation
#
# Steps (each resumes from its checkpoint or parts, and skips what is finished; results/validation/README.md):
#   base             the study's circle.base alone (`sandswim swim configs/validation_study.toml`: the same run)
#   drag_paper_link  configs/drag_paper_link.toml's drag (issue 11 item 3)
#   drag_wake        configs/drag_wake.toml's drag and return pass through its own wake (issue 11 item 6)
#   study            the convergence campaign, configs/validation_study.toml
#   validation       the comparison campaign, configs/validation.toml
#   calibration      that campaign's calibration drags alone, on THREADS (default 2) threads, into its folder
#                    (validation/calibration/<drag digest>) as the campaign would run them; each finished drag is
#                    a small committed part, so the 28 drags go on from a fresh clone where they stopped
#   study:N          the study's run N alone (its index in the campaign, 0-21), on THREADS (default 2) threads,
#                    into its campaign folder exactly as the campaign would run it: to fit one run into what is
#                    left of a session (`python -m validation.analysis.convergence cost` gives each run's steps)
#   validation:N     the same for the comparison campaign's run N (configs/validation.toml, 0-6)
# Why a snapshot: Taichi compiles kernels from the source files when a kernel is first called, so editing dem/
# while a run is going breaks it. The snapshot is `git archive HEAD` (uncommitted edits are not in it) under
# $SANDSWIM_SNAPSHOTS (default /tmp/sandswim-snapshots), and its commit goes into the log's first lines and
# PROVENANCE.md. THREADS is run.threads (in no digest; default 2 for the single runs: base, the drags, calibration, study:N; 1
# for the campaigns); WORKERS the campaigns' runs at once (`sandswim campaign run --workers`, default 2): two runs
# side by side on one core each give 1.33x the throughput of one on two threads (configs/validation_study.toml).
# KEEP_AWAKE is run.keep_awake (default true; in no digest): one idle-priority busy loop per core while a run lasts,
# since on these VMs an idle vCPU halts and every parallel loop of a step then waits for it to wake (README,
# Benchmarks: the study's bed steps 1.17x faster on 2 threads with it, the same bits).
# The job's log is results/validation/logs/<date>-<steps>.log (not committed); the kill command it prints stops the running step
# with a checkpoint of its current step (dem.simulation). DRY_RUN=1 prints the commands instead of running them.
set -euo pipefail
ROOT=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
cd "$ROOT"
[ $# -ge 1 ] || { echo "usage: $0 STEP... (base, drag_paper_link, drag_wake, study, study:N, validation, validation:N, calibration)" >&2; exit 2; }
for step in "$@"; do
  case $step in base|drag_paper_link|drag_wake|study|validation|calibration|study:[0-9]|study:[0-9][0-9]|validation:[0-9]|validation:[0-9][0-9]) ;;
    *) echo "$0: unknown step '$step'" >&2; exit 2;; esac
done
COMMIT=$(git rev-parse HEAD)
SNAP=${SANDSWIM_SNAPSHOTS:-/tmp/sandswim-snapshots}/$COMMIT
if [ ! -d "$SNAP" ]; then
  mkdir -p "$SNAP.tmp" && git archive HEAD | tar -x -C "$SNAP.tmp" && mv "$SNAP.tmp" "$SNAP"
fi
SINGLE_THREADS=${THREADS:-2}
THREADS=${THREADS:-1}
WORKERS=${WORKERS:-2}
KEEP_AWAKE=${KEEP_AWAKE:-true}
PY="$ROOT/.venv/bin/python"
LOGS=${SANDSWIM_LOGS:-results/validation/logs}
mkdir -p "$LOGS"
LOG="$LOGS/$(date -u +%Y%m%dT%H%M%SZ)-$(IFS=-; echo "$*").log"
base_digest=$(cd "$SNAP" && PYTHONPATH="$SNAP" "$PY" -c \
  "from validation.config import load_campaign as l; print(next(r.digest for r in l('configs/validation_study.toml').runs() if r.group == 'circle.base'))")
calibration_digest=$(cd "$SNAP" && PYTHONPATH="$SNAP" "$PY" -c \
  "from validation.config import load_config; print(load_config('configs/validation.toml').drag_digest())")

sandswim() {
  if [ -n "${DRY_RUN:-}" ]; then echo "sandswim $*"; return 0; fi
  (cd "$SNAP" && PYTHONPATH="$SNAP" exec "$PY" -m validation.cli "$@")
}

one_run() {  # campaign $1's run $2 alone (study: configs/validation_study.toml into results/validation/study;
             # validation: configs/validation.toml into results/validation/validation), as the campaign's worker
             # would run it (validation.campaign.execute_run)
  local config=configs/validation_study.toml
  [ "$1" = validation ] && config=configs/validation.toml
  if [ -n "${DRY_RUN:-}" ]; then echo "$1 run $2 alone ($config), $SINGLE_THREADS threads"; return 0; fi
  (cd "$SNAP" && PYTHONPATH="$SNAP" exec "$PY" -c "
import sys
from validation.campaign import execute_run, run_dir
from validation.config import load_campaign, parse_overrides
r = load_campaign('$config',
                  parse_overrides(['run.threads=$SINGLE_THREADS', 'run.keep_awake=$KEEP_AWAKE'])).runs()[$2]
print(f'run {r.index} [{r.label()}] {r.digest} (progress: its progress.log)', flush=True)
o = execute_run(r.config.resolved(), str(run_dir('$ROOT/results/validation/$1', r)))
print(o['status'], o.get('error') or '', flush=True)
from validation.campaign import refresh_manifest  # the manifest sees the run (as \`sandswim campaign refresh\`)
refresh_manifest(load_campaign('$config'), '$ROOT/results/validation/$1', source='$config')
sys.exit(o['status'] not in ('finished', 'skipped'))")
}

run_steps() {
  echo "commit $COMMIT, snapshot $SNAP, threads $THREADS (single runs $SINGLE_THREADS), workers $WORKERS, keep_awake $KEEP_AWAKE, started $(date -u +%FT%TZ), $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg)"
  for step in "$@"; do
    echo "== $step $(date -u +%FT%TZ)"
    case $step in
      base) sandswim swim configs/validation_study.toml --set run.threads="$SINGLE_THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --out "$ROOT/results/validation/study/runs/$base_digest" ;;
      drag_paper_link) sandswim drag configs/drag_paper_link.toml --set run.threads="$SINGLE_THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --out "$ROOT/results/validation/drag_paper_link" ;;
      drag_wake) sandswim drag configs/drag_wake.toml --set run.threads="$SINGLE_THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --out "$ROOT/results/validation/drag_wake" ;;
      study) sandswim campaign run configs/validation_study.toml --set run.threads="$THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --workers "$WORKERS" --out "$ROOT/results/validation/study" ;;
      validation) sandswim campaign run configs/validation.toml --set run.threads="$THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --workers "$WORKERS" --out "$ROOT/results/validation/validation" ;;
      calibration) sandswim drag configs/validation.toml --set run.threads="$SINGLE_THREADS" --set run.keep_awake="$KEEP_AWAKE" \
                --out "$ROOT/results/validation/validation/calibration/$calibration_digest" ;;
      study:*) one_run study "${step#study:}" ;;
      validation:*) one_run validation "${step#validation:}" ;;
    esac
    rc=$?
    echo "== $step ended with status $rc at $(date -u +%FT%TZ)"
    [ $rc -eq 0 ] || return $rc
  done
}

export SNAP PY ROOT COMMIT THREADS SINGLE_THREADS WORKERS KEEP_AWAKE base_digest calibration_digest DRY_RUN
# its own process group (setsid), so that one kill reaches the run itself, which checkpoints and stops
setsid nohup bash -c "$(declare -f sandswim one_run run_steps)"'; run_steps "$@"' continue "$@" > "$LOG" 2>&1 < /dev/null &
echo "started $* (process group $!): log $LOG; stop with: kill -TERM -- -$!"
