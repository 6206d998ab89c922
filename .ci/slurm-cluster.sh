#!/usr/bin/env bash
# A throw-away one-node SLURM cluster on this machine (Debian's slurmctld + slurmd + munge), for the
# cluster tests (tests/cluster/) and for trying workflow/profiles/slurm by hand.
#
#   .ci/slurm-cluster.sh install       apt-get the packages if they are missing (root)
#   .ci/slurm-cluster.sh up DIR        configure and start munged, slurmctld, slurmd with all their
#                                      state, sockets, logs and the slurm.conf under DIR; wait until
#                                      sinfo shows the node idle; print  export SLURM_CONF=DIR/slurm.conf
#   .ci/slurm-cluster.sh down DIR      cancel the cluster's jobs, stop the daemons started by `up DIR`
#
# The node is this machine with the CPUs and memory `slurmd -C` reports and no GPUs (no gres); one
# partition "debug" (the default). The daemons listen on free TCP ports picked at start-up, munged on
# a socket under DIR (no /run/munge, no systemd). One path outside DIR: /etc/slurm/slurm.conf becomes
# a link to DIR/slurm.conf while the cluster is up, because the Snakemake job step runs `srun` with
# every SLURM_* variable (SLURM_CONF too) removed, so the clients inside a job look there; `up`
# refuses to start if that file already exists (a machine configured for another cluster), `down`
# removes the link. Needs root (slurmd runs the jobs as their users).
set -euo pipefail

PACKAGES=(slurmctld slurmd slurm-client munge)
ETC_CONF=/etc/slurm/slurm.conf

die() { echo "slurm-cluster: $*" >&2; exit 1; }

install() {
  if command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch >/dev/null \
     && command -v munged >/dev/null; then
    return 0
  fi
  [ "$(id -u)" = 0 ] || die "installing ${PACKAGES[*]} needs root"
  command -v apt-get >/dev/null || die "no apt-get: install ${PACKAGES[*]} with your package manager"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null
}

free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

up() {
  local dir=$1
  [ "$(id -u)" = 0 ] || die "starting slurmd needs root"
  for exe in munged slurmctld slurmd sinfo; do
    command -v "$exe" >/dev/null || die "$exe not found (run: $0 install)"
  done
  if [ -L "$ETC_CONF" ] && [ ! -e "$ETC_CONF" ]; then
    rm -f "$ETC_CONF"  # left dangling by a test cluster that was not taken down
  fi
  if [ -e "$ETC_CONF" ]; then
    die "$ETC_CONF exists: this machine is configured for a SLURM cluster already; not starting a test cluster"
  fi
  mkdir -p "$dir"
  dir=$(cd "$dir" && pwd)
  chmod 700 "$dir"
  mkdir -p "$dir/munge" "$dir/ctld" "$dir/spool" "$dir/log"
  chmod 700 "$dir/munge"

  # munge: a private key and socket
  dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$dir/munge/munge.key"
  munged --force --key-file="$dir/munge/munge.key" --socket="$dir/munge/munge.socket" \
    --pid-file="$dir/munge/munged.pid" --log-file="$dir/log/munged.log" --seed-file="$dir/munge/munged.seed"

  # this machine as the one node: what slurmd detects (CPUs, sockets, cores, threads, RealMemory)
  local host node ctld_port slurmd_port
  host=$(hostname -s)
  node=$(slurmd -C | head -n 1 | sed -e "s/^NodeName=[^ ]*/NodeName=$host/")
  ctld_port=$(free_port)
  slurmd_port=$(free_port)
  while [ "$slurmd_port" = "$ctld_port" ]; do slurmd_port=$(free_port); done
  cat >"$dir/slurm.conf" <<EOF
# written by .ci/slurm-cluster.sh up $dir
ClusterName=havefun-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$dir/munge/munge.socket
CredType=cred/munge
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/spool/%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
PlugStackConfig=$dir/plugstack.conf
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
# a cancelled or timed-out job gets SIGTERM, then SIGKILL KillWait seconds later
KillWait=5
# finished jobs stay visible to squeue for an hour: the Snakemake executor's status queries, and the
# cluster tests read every job a workflow ran (on a loaded machine one test outlasted 5 minutes)
MinJobAge=3600
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
  : >"$dir/plugstack.conf"
  mkdir -p "$(dirname "$ETC_CONF")"
  ln -s "$dir/slurm.conf" "$ETC_CONF"
  # shellcheck disable=SC2064
  trap "down '$dir' >/dev/null 2>&1 || true" ERR

  slurmctld -f "$dir/slurm.conf"
  local i
  for i in $(seq 1 40); do
    SLURM_CONF="$dir/slurm.conf" scontrol ping >/dev/null 2>&1 && break
    sleep 0.25
  done
  slurmd -f "$dir/slurm.conf"

  export SLURM_CONF="$dir/slurm.conf"
  local state=""
  for i in $(seq 1 120); do
    state=$(sinfo -h -N -o %t 2>/dev/null | head -n 1 || true)
    [ "$state" = idle ] && break
    sleep 0.5
  done
  if [ "$state" != idle ]; then
    echo "slurm-cluster: the node did not become idle (state '${state:-none}'); logs:" >&2
    tail -n 20 "$dir/log/slurmctld.log" "$dir/log/slurmd.log" >&2 || true
    down "$dir"
    exit 1
  fi
  echo "export SLURM_CONF=$dir/slurm.conf"
}

stop_pidfiles() {
  # SIGTERM to every daemon at once, then wait (each takes about 2 s); SIGKILL after 10 s
  local pidfile pid pids=() i
  for pidfile in "$@"; do
    [ -f "$pidfile" ] || continue
    pid=$(cat "$pidfile")
    if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
      kill "$pid" 2>/dev/null || true
      pids+=("$pid")
    fi
    rm -f "$pidfile"
  done
  for pid in "${pids[@]}"; do
    for i in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || continue 2; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
  done
}

down() {
  local dir=$1
  [ -f "$dir/slurm.conf" ] || die "no cluster under $dir (no slurm.conf)"
  export SLURM_CONF="$dir/slurm.conf"
  if [ -f "$dir/slurmctld.pid" ] && command -v scancel >/dev/null; then
    local ids i
    ids=$(squeue -h -o %i 2>/dev/null || true)
    # shellcheck disable=SC2086
    [ -z "$ids" ] || scancel $ids 2>/dev/null || true
    for i in $(seq 1 40); do
      [ -z "$(squeue -h -t running,completing -o %i 2>/dev/null)" ] && break
      sleep 0.25
    done
  fi
  stop_pidfiles "$dir/slurmd.pid" "$dir/slurmctld.pid"
  stop_pidfiles "$dir/munge/munged.pid"
  if [ -L "$ETC_CONF" ] && [ "$(readlink "$ETC_CONF")" = "$(cd "$dir" && pwd)/slurm.conf" ]; then
    rm -f "$ETC_CONF"
  fi
}

case "${1:-}" in
  install) install ;;
  up) [ $# = 2 ] || die "usage: $0 up DIR"; up "$2" ;;
  down) [ $# = 2 ] || die "usage: $0 down DIR"; down "$2" ;;
  *) die "usage: $0 install | up DIR | down DIR" ;;
esac
