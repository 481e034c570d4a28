#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for `gas-etl sweep run --executor slurm` and its tests:
# munged, slurmctld and slurmd with a minimal slurm.conf (this host as the only node with its CPUs and memory,
# one partition). Needs root and Debian's slurm-wlm and munge (`install` installs them with apt).
#
#   scripts/slurm-local.sh install   # apt-get install slurm-wlm munge
#   scripts/slurm-local.sh start     # write /etc/slurm/slurm.conf, start the daemons, wait until the node is idle
#   scripts/slurm-local.sh stop
#   scripts/slurm-local.sh status
set -euo pipefail

conf_dir=/etc/slurm
conf=$conf_dir/slurm.conf
spool=/var/spool/gas-slurm

need_root() {
  if [ "$(id -u)" -ne 0 ]; then
    echo "error: $0 $1 needs root (it starts system daemons); fix: run it with sudo" >&2
    exit 2
  fi
}

install() {
  need_root install
  if command -v slurmctld >/dev/null && command -v munged >/dev/null; then
    echo "slurm-wlm and munge are installed"
    return
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
  echo "installed slurm-wlm and munge"
}

write_conf() {
  local host cpus mem_mb
  host=$(hostname -s)
  cpus=$(nproc)
  # 90 % of the memory, in MB: slurmd refuses a node that claims more than it has
  mem_mb=$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
  mkdir -p "$conf_dir" "$spool/ctld" "$spool/d"
  cat >"$conf" <<EOF
# Written by gas-etl's scripts/slurm-local.sh: a one-node cluster on $host.
ClusterName=gas-local
SlurmctldHost=$host
AuthType=auth/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$spool/ctld
SlurmdSpoolDir=$spool/d
SlurmctldPidFile=/run/gas-slurmctld.pid
SlurmdPidFile=/run/gas-slurmd.pid
SlurmctldLogFile=/var/log/gas-slurmctld.log
SlurmdLogFile=/var/log/gas-slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MinJobAge=3600
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

start() {
  need_root start
  command -v slurmctld >/dev/null || { echo "error: slurmctld is not installed; fix: $0 install" >&2; exit 2; }
  command -v munged >/dev/null || { echo "error: munged is not installed; fix: $0 install" >&2; exit 2; }
  if ! pgrep -x munged >/dev/null; then
    if [ ! -s /etc/munge/munge.key ]; then
      mkdir -p /etc/munge
      dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge 2>/dev/null || true
    chmod 0400 /etc/munge/munge.key
    mkdir -p /run/munge && chown munge:munge /run/munge
    runuser -u munge -- /usr/sbin/munged
  fi
  write_conf
  pgrep -x slurmctld >/dev/null || slurmctld
  pgrep -x slurmd >/dev/null || slurmd
  for _ in $(seq 1 60); do
    if scontrol ping 2>/dev/null | grep -q UP && sinfo -h -o %T 2>/dev/null | grep -Eq '^idle|^mixed|^allocated'; then
      echo "slurm: $(sinfo -h -o '%P %D node, %c CPUs, %T')"
      return
    fi
    sleep 1
  done
  echo "error: the Slurm node did not come up within 60 s; see /var/log/gas-slurmctld.log and /var/log/gas-slurmd.log" >&2
  exit 1
}

stop() {
  need_root stop
  pkill -x slurmd 2>/dev/null || true
  pkill -x slurmctld 2>/dev/null || true
  echo "slurm stopped (munged left running)"
}

case "${1:-}" in
  install) install ;;
  start) start ;;
  stop) stop ;;
  status) scontrol ping; sinfo ;;
  *) echo "usage: $0 install|start|stop|status" >&2; exit 2 ;;
esac
