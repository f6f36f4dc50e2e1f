#!/usr/bin/env bash
# A one-node Slurm cluster for the tests, from Debian's packages (slurm-wlm and munge), private
# to a folder: its own slurm.conf, spool and logs under DIR, found by the commands through
# SLURM_CONF. Nothing under /etc/slurm is touched.
#
#   scripts/slurm/cluster.sh start DIR   installs the packages if missing, starts munged (unless
#                                        one answers already), slurmctld and slurmd, and waits
#                                        until the node is idle; prints `export SLURM_CONF=…`
#   scripts/slurm/cluster.sh stop DIR    stops the daemons it started
#
# Needs root (or sudo) to install and to run the daemons.
set -euo pipefail
action="${1:?usage: cluster.sh start|stop DIR}"
dir="$(mkdir -p "${2:?usage: cluster.sh start|stop DIR}" && cd "$2" && pwd)"
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
conf="$dir/slurm.conf"
export SLURM_CONF="$conf"

stop() {
  if [ -f "$dir/slurmctld.pid" ] || [ -f "$dir/slurmd.pid" ]; then
    # Ends slurmctld and every slurmd; the pid files cover a controller that no longer answers.
    timeout 20 scontrol shutdown >/dev/null 2>&1 || true
    for p in slurmd slurmctld; do
      if [ -f "$dir/$p.pid" ]; then
        pid="$(cat "$dir/$p.pid")"
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        kill -9 "$pid" 2>/dev/null || true
        rm -f "$dir/$p.pid"
      fi
    done
  fi
  if [ -f "$dir/munged.started" ]; then
    pid="$(cat /run/munge/munged.pid 2>/dev/null || true)"
    [ -n "$pid" ] && $sudo kill "$pid" 2>/dev/null || true
    rm -f "$dir/munged.started"
  fi
  echo "slurm: stopped"
}

if [ "$action" = stop ]; then
  stop
  exit 0
fi
[ "$action" = start ] || { echo "usage: cluster.sh start|stop DIR" >&2; exit 2; }

need=()
command -v slurmctld >/dev/null 2>&1 || need+=(slurm-wlm)
command -v munged >/dev/null 2>&1 || need+=(munge)
if [ ${#need[@]} -gt 0 ]; then
  echo "slurm: installing ${need[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}" >/dev/null
fi

# munge: the key the package made; the daemon unless one answers already.
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  if [ ! -f /etc/munge/munge.key ]; then
    $sudo mungekey --create 2>/dev/null || $sudo /usr/sbin/create-munge-key -f
    $sudo chown munge:munge /etc/munge/munge.key
  fi
  $sudo mkdir -p /run/munge
  $sudo chown munge:munge /run/munge
  $sudo runuser -u munge -- /usr/sbin/munged
  touch "$dir/munged.started"
  for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
  munge -n | unmunge >/dev/null || { echo "slurm: munged does not answer" >&2; exit 1; }
fi

host="$(hostname -s)"
cpus="$(nproc)"
mkdir -p "$dir/spool/ctld" "$dir/spool/d" "$dir/log"
cat > "$conf" <<EOF
ClusterName=ifoc-test
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
SlurmctldPort=6917
SlurmdPort=6918
StateSaveLocation=$dir/spool/ctld
SlurmdSpoolDir=$dir/spool/d
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/pgid
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=rig Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

trap 'echo "slurm: start failed; logs:" >&2; tail -n 20 "$dir"/log/*.log >&2 || true; stop' ERR
slurmctld -f "$conf"
slurmd -f "$conf"
for _ in $(seq 150); do
  state="$(sinfo -h -N -o %t 2>/dev/null | head -n 1 || true)"
  [ "$state" = idle ] && break
  sleep 0.2
done
[ "$state" = idle ] || { echo "slurm: the node is '$state', not idle" >&2; false; }
trap - ERR
echo "slurm: $(sinfo --version) up on $host ($cpus CPUs), SLURM_CONF=$conf"
echo "export SLURM_CONF=$conf"
