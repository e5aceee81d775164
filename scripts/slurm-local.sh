#!/usr/bin/env bash
# A throwaway single-node Slurm cluster on this machine, for tests/reproduce.rs and
# docs/cluster.md: `scripts/slurm-local.sh start DIR` installs Debian's slurm-wlm and munge if
# missing, writes DIR/slurm.conf, starts munged, slurmctld and slurmd (as root, state under
# DIR, ports 16817/16818 so a real cluster's daemons are not disturbed) and waits until the
# node is idle; `stop DIR` ends them. Clients then need SLURM_CONF=DIR/slurm.conf.
set -euo pipefail
cmd=${1:?usage: slurm-local.sh start|stop DIR}
DIR=$(mkdir -p "${2:?usage: slurm-local.sh start|stop DIR}" && cd "$2" && pwd)
log() { printf '[slurm-local] %s\n' "$*" >&2; }

stop() {
  for p in slurmd slurmctld munged; do
    [ -f "$DIR/$p.pid" ] && kill "$(cat "$DIR/$p.pid")" 2>/dev/null || true
  done
  sleep 1
}

if [ "$cmd" = stop ]; then stop; exit 0; fi
[ "$cmd" = start ] || { echo "usage: slurm-local.sh start|stop DIR" >&2; exit 2; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  log "apt-get install slurm-wlm munge"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq slurm-wlm munge >/dev/null
fi
[ "$(id -u)" -eq 0 ] || { echo "slurm-local.sh needs root (it runs the daemons as root)" >&2; exit 2; }

HOST=$(hostname -s)
CPUS=$(nproc)
mkdir -p "$DIR/state" "$DIR/spool" "$DIR/munge" "$DIR/log"
# munge: a private key and socket under DIR.
if [ ! -f "$DIR/munge/munge.key" ]; then
  dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$DIR/munge/munge.key"
fi
SOCK="$DIR/munge/munge.socket"
munged --force --key-file="$DIR/munge/munge.key" --socket="$SOCK" \
  --pid-file="$DIR/munged.pid" --log-file="$DIR/log/munged.log" --seed-file="$DIR/munge/seed"
cat > "$DIR/slurm.conf" <<CONF
ClusterName=seqattack
SlurmctldHost=$HOST
SlurmctldPort=16817
SlurmdPort=16818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$SOCK
CredType=cred/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
SchedulerParameters=sched_interval=2,sched_min_interval=0
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
NodeName=$HOST CPUs=$CPUS State=UNKNOWN
PartitionName=main Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF="$DIR/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 1 60); do
  if sinfo -h -o %T 2>/dev/null | grep -q idle; then
    log "up: SLURM_CONF=$SLURM_CONF"
    exit 0
  fi
  sleep 1
done
log "node did not become idle; logs in $DIR/log"
tail -20 "$DIR/log/slurmctld.log" "$DIR/log/slurmd.log" >&2 || true
stop
exit 1
