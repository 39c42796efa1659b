#!/usr/bin/env bash
# A repeatable check of the Slurm path on one machine (Debian's slurm-wlm and munge, as root):
# a single-node Slurm on localhost, the smoke grid as an array job of 3 tasks, then the same
# grid swept locally; the two reports must be the same. Usage: deploy/slurm/check.sh [WORKDIR]
set -euo pipefail
cd "$(dirname "$0")/../.."
work=$(realpath -m "${1:-runs/slurm-check}")
py=.venv/bin/python
command -v slurmctld >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge
rm -rf "$work" && mkdir -p "$work"/{spool,state,log}

# munge (Slurm's authentication), with a key of its own
[[ -s /etc/munge/munge.key ]] || { dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null; }
chown munge:munge /etc/munge/munge.key && chmod 600 /etc/munge/munge.key
install -d -o munge -g munge -m 755 /run/munge
pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged

node=$(hostname -s)
cpus=$(nproc)
cat > /etc/slurm/slurm.conf <<CONF
ClusterName=bagsac-check
SlurmctldHost=$node
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
NodeName=$node CPUs=$cpus State=UNKNOWN
PartitionName=check Nodes=$node Default=YES MaxTime=INFINITE State=UP
CONF
pkill -x slurmctld || true; pkill -x slurmd || true; sleep 1
slurmctld -c && slurmd
for _ in $(seq 30); do sinfo -h -o %T 2>/dev/null | grep -q idle && break; sleep 1; done
sinfo

# the smoke grid over 3 array tasks of one CPU each, then locally
$py -m experiments.slurm smoke --tasks 3 --cpus 1 --time 00:20:00 --runs-dir "$work/slurm" \
    --results "$work/none" --submit
while squeue -h | grep -q .; do sleep 5; done
$py -m experiments.sweep smoke --jobs 1 --runs-dir "$work/local" --results "$work/none" --refresh 60
$py -m experiments.report --runs-dir "$work/slurm" --out "$work/report-slurm" --no-plots > /dev/null
$py -m experiments.report --runs-dir "$work/local" --out "$work/report-local" --no-plots > /dev/null
if diff <(sed "s#$work/slurm#DIR#g" "$work/report-slurm/report.md") \
        <(sed "s#$work/local#DIR#g" "$work/report-local/report.md") > "$work/report.diff"; then
  echo "slurm check: the array job's report equals the local sweep's ($work)"
else
  echo "slurm check: the reports differ ($work/report.diff)"; exit 1
fi
