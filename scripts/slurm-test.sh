#!/usr/bin/env bash
# A real Slurm test of `cppo sweep`: starts a single-node Slurm cluster on this machine (munged
# as user munge, slurmctld, slurmd; a generated slurm.conf in a temporary folder, nothing in
# /etc is changed), submits the emitted job array of a tiny 2 variants × 2 seeds sweep with its
# dependent collect job, waits (bounded), and checks that summary.csv, evals.csv and curves.csv
# are byte-identical to a local `cppo compare` of the same file. The daemons it started are
# stopped by PID on every exit path. Needs root (slurmd runs jobs as their user); installs
# Debian's slurm-wlm and munge when they are missing.
# Usage: scripts/slurm-test.sh   (CPPO_BIN=path/to/cppo to test another binary; SLURM_TEST_KEEP=1
# keeps the temporary folder)
set -euo pipefail
cd "$(dirname "$0")/.."
export LC_ALL=C

log() { echo "slurm-test: $*"; }
die() { echo "slurm-test: error: $*" >&2; exit 1; }

[[ $(id -u) -eq 0 ]] || die "needs root: slurmd must be able to start jobs (run it with sudo)"

missing=()
for c in munged slurmctld slurmd sbatch squeue scontrol; do
  command -v "$c" > /dev/null || missing+=("$c")
done
if [[ ${#missing[@]} -gt 0 ]]; then
  log "installing slurm-wlm and munge (missing: ${missing[*]})"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq slurm-wlm munge > /dev/null
fi
id munge > /dev/null 2>&1 || die "the munge package did not create the user munge"

if [[ -n "${CPPO_BIN:-}" ]]; then
  bin=$(realpath "$CPPO_BIN")
else
  cargo build --locked -q -p cppo-cli
  bin=$(realpath target/debug/cppo)
fi

tmp=$(mktemp -d /tmp/cppo-slurm.XXXXXX)
chmod 755 "$tmp"
pids=()
cleanup() {
  local rc=$?
  # Stop only what this script started, by PID, newest first.
  for ((i = ${#pids[@]} - 1; i >= 0; i--)); do
    kill "${pids[i]}" 2> /dev/null || true
  done
  for p in "${pids[@]}"; do
    for _ in $(seq 50); do kill -0 "$p" 2> /dev/null || break; sleep 0.1; done
    kill -9 "$p" 2> /dev/null || true
  done
  if [[ $rc -ne 0 ]]; then
    for f in munge/munged.log slurmctld.log slurmctld.out slurmd.out slurmd.log sweep/slurm/logs/*; do
      [[ -f "$tmp/$f" ]] || continue
      echo "---- $f (last lines)" >&2
      tail -n 20 "$tmp/$f" >&2
    done
  fi
  if [[ $rc -eq 0 && -z "${SLURM_TEST_KEEP:-}" ]]; then
    rm -rf "$tmp"
  else
    echo "slurm-test: files kept in $tmp" >&2
  fi
  exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# munged, as user munge, with its own key and socket.
mkdir -p "$tmp/munge"
dd if=/dev/urandom of="$tmp/munge/munge.key" bs=1024 count=1 status=none
chown -R munge:munge "$tmp/munge"
chmod 755 "$tmp/munge"  # munged wants its socket folder searchable by all
chmod 600 "$tmp/munge/munge.key"
socket=$tmp/munge/munge.socket
setpriv --reuid munge --regid munge --init-groups -- \
  munged --foreground --socket="$socket" --key-file="$tmp/munge/munge.key" \
  --pid-file="$tmp/munge/munged.pid" --seed-file="$tmp/munge/munged.seed" \
  --log-file="$tmp/munge/munged.log" > /dev/null 2>&1 &
pids+=($!)
for _ in $(seq 100); do [[ -S "$socket" ]] && break; sleep 0.1; done
[[ -S "$socket" ]] || die "munged did not start (see $tmp/munge/munged.log)"
munge --socket="$socket" -n | unmunge --socket="$socket" > /dev/null \
  || die "munge cannot validate its own credential"

# Two free TCP ports for slurmctld and slurmd.
free_port() {
  local p
  for p in $(shuf -i 20000-60000 -n 50); do
    if ! (exec 3<> "/dev/tcp/127.0.0.1/$p") 2> /dev/null; then echo "$p"; return; fi
  done
  die "no free TCP port"
}
ctld_port=$(free_port)
slurmd_port=$(free_port)
[[ $ctld_port != "$slurmd_port" ]] || slurmd_port=$((ctld_port + 1))
host=$(hostname -s)
cpus=$(nproc)
mkdir -p "$tmp/state" "$tmp/spool"
cat > "$tmp/slurm.conf" << EOF
# Single-node test cluster of scripts/slurm-test.sh.
ClusterName=cppotest
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/slurmctld.log
SlurmdLogFile=$tmp/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$tmp/slurm.conf

slurmctld -D -i -f "$SLURM_CONF" > "$tmp/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -f "$SLURM_CONF" -N "$host" > "$tmp/slurmd.out" 2>&1 &
pids+=($!)
state=""
for _ in $(seq 60); do
  state=$(sinfo -h -n "$host" -o %T 2> /dev/null || true)
  [[ $state == idle ]] && break
  sleep 1
done
[[ $state == idle ]] || die "the node did not become idle within 60 s (state: '${state:-none}')"
log "cluster up: node $host idle with $cpus CPUs (slurmctld port $ctld_port, slurmd port $slurmd_port)"

# The tiny sweep: 2 variants × 2 seeds, 2 epochs of 256 steps each.
cat > "$tmp/tiny-sweep.toml" << 'EOF'
seeds = [0, 1]
eval_episodes = 3
table_last_epochs = 2

[set]
"train.epochs" = 2
"train.steps_per_epoch" = 256
"train.num_envs" = 4
"train.wall_clock" = false
"algo.minibatch_size" = 64
"algo.hidden" = [16, 16]
"env.scenario" = "crossing"

[[variants]]
name = "ppo"
set = { "algo.kind" = "ppo" }

[[variants]]
name = "cppo"
set = { "algo.kind" = "cppo" }
EOF
"$bin" compare --config "$tmp/tiny-sweep.toml" --out "$tmp/compare" --quiet > /dev/null
"$bin" sweep plan "$tmp/tiny-sweep.toml" --out "$tmp/sweep"
"$bin" sweep emit slurm "$tmp/sweep" --time 00:10:00 --cpus-per-task 1 --partition debug
submitted=$(bash "$tmp/sweep/slurm/submit.sh")
log "$submitted"
read -r array collect <<< "$(sed -E 's/^array job ([0-9]+) .* collect job ([0-9]+)$/\1 \2/' <<< "$submitted")"
[[ $array =~ ^[0-9]+$ && $collect =~ ^[0-9]+$ ]] || die "cannot read the job ids from: $submitted"

waited=0
while [[ -n $(squeue -h -j "$array,$collect" -o %i 2> /dev/null) ]]; do
  ((waited < 300)) || die "the jobs did not finish within 300 s: $(squeue -h -j "$array,$collect")"
  sleep 1
  waited=$((waited + 1))
done
log "array and collect jobs ended after about $waited s"

# Every array task and the collect job must have ended COMPLETED with exit code 0:0.
scontrol -o show job "$array" > "$tmp/array-jobs.txt"
tasks=$(grep -c 'ArrayTaskId=' "$tmp/array-jobs.txt" || true)
completed=$(grep -c 'JobState=COMPLETED .*ExitCode=0:0' "$tmp/array-jobs.txt" || true)
sed -E 's/.* ArrayTaskId=([0-9]+) .* JobState=([A-Z]+) .* ExitCode=([0-9:]+) .*/slurm-test:   array task \1: \2, exit code \3/' "$tmp/array-jobs.txt" 
[[ $tasks -eq 4 && $completed -eq 4 ]] \
  || die "$completed of $tasks array tasks completed (expected 4 of 4): $(cat "$tmp/array-jobs.txt")"
scontrol -o show job "$collect" | grep -q 'JobState=COMPLETED .*ExitCode=0:0' \
  || die "the collect job did not complete: $(scontrol -o show job "$collect")"
log "collect job log: $(cat "$tmp/sweep/slurm/logs/collect.out")"

for f in summary.csv evals.csv curves.csv; do
  cmp "$tmp/compare/$f" "$tmp/sweep/$f" || die "$f of the Slurm sweep differs from the local compare"
  log "$f: byte-identical to the local compare ($(wc -l < "$tmp/sweep/$f") lines, sha256 $(sha256sum < "$tmp/sweep/$f" | cut -c1-16))"
done
log "passed"
