#!/usr/bin/env bash
# A real single-node Slurm (munged + slurmctld + slurmd from Debian's slurm-wlm packages) for the
# tests of `fomo-eval slurm`, with its own ports, spool, state and pid files under STATE_DIR.
#
#   scripts/slurm_local.sh install            apt-get the packages if absent (root)
#   scripts/slurm_local.sh start STATE_DIR    write STATE_DIR/slurm.conf, start the daemons,
#                                             wait for the node to be idle; prints `export SLURM_CONF=...`
#   scripts/slurm_local.sh stop STATE_DIR     stop the daemons it started (by pid)
#
# Needs root (Slurm's daemons run as SlurmUser=root here, munged as user munge).
set -euo pipefail

cmd=${1:?usage: slurm_local.sh install|start STATE_DIR|stop STATE_DIR}

install() {
  if command -v slurmctld >/dev/null && command -v slurmd >/dev/null && command -v sbatch >/dev/null && command -v munged >/dev/null; then
    return 0
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null
}

start() {
  local state=$1
  mkdir -p "$state"/{spool,ctld,log,run}
  state=$(cd "$state" && pwd)
  # munge: one key for the machine, a socket directory owned by munge, the daemon as user munge.
  if [ ! -f /etc/munge/munge.key ]; then
    mungekey -c -f -k /etc/munge/munge.key
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
  fi
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  if ! munge -n >/dev/null 2>&1; then
    runuser -u munge -- munged
    touch "$state/run/munged.ours" # stopped again by `stop`
  fi
  local host cpus mem base
  host=$(hostname -s)
  cpus=$(nproc)
  mem=$(($(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024))
  # Ports of our own, away from a site's 6817/6818 (and from another test's, by pid).
  base=$((20000 + ($$ % 2000) * 2))
  cat >"$state/slurm.conf" <<EOF
ClusterName=fomo-test
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=$base
SlurmdPort=$((base + 1))
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/run/slurmctld.pid
SlurmdPidFile=$state/run/slurmd.pid
SlurmctldLogFile=$state/log/slurmctld.log
SlurmdLogFile=$state/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
ReturnToService=2
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1
MinJobAge=300
JobRequeue=1
KillWait=30
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
  export SLURM_CONF=$state/slurm.conf
  slurmctld -f "$SLURM_CONF"
  slurmd -f "$SLURM_CONF"
  for _ in $(seq 1 60); do
    if sinfo -h -o %t 2>/dev/null | grep -q idle; then
      echo "export SLURM_CONF=$SLURM_CONF"
      return 0
    fi
    sleep 0.5
  done
  echo "slurm_local: the node did not come up idle within 30 s; see $state/log/" >&2
  sinfo >&2 || true
  return 1
}

stop() {
  local state=$1
  for d in slurmd slurmctld; do
    local f="$state/run/$d.pid"
    if [ -f "$f" ]; then
      kill "$(cat "$f")" 2>/dev/null || true
    fi
  done
  # Give them a moment, then make sure (a test must not leave daemons behind).
  for _ in $(seq 1 20); do
    local alive=0
    for d in slurmd slurmctld; do
      local f="$state/run/$d.pid"
      [ -f "$f" ] && kill -0 "$(cat "$f")" 2>/dev/null && alive=1
    done
    if [ $alive = 0 ]; then
      stop_munged "$state"
      return 0
    fi
    sleep 0.25
  done
  for d in slurmd slurmctld; do
    local f="$state/run/$d.pid"
    [ -f "$f" ] && kill -9 "$(cat "$f")" 2>/dev/null || true
  done
  stop_munged "$state"
}

stop_munged() {
  if [ -f "$1/run/munged.ours" ] && [ -f /run/munge/munged.pid ]; then
    kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true
    rm -f "$1/run/munged.ours"
  fi
}

case $cmd in
  install) install ;;
  start) start "${2:?STATE_DIR}" ;;
  stop) stop "${2:?STATE_DIR}" ;;
  *) echo "usage: slurm_local.sh install|start STATE_DIR|stop STATE_DIR" >&2; exit 2 ;;
esac
