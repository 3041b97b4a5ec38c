#!/bin/bash
# A throw-away one-node Slurm cluster under one directory, for tests and trials.
#
#   scripts/slurm_cluster.sh start DIR   # prints `export SLURM_CONF=DIR/slurm.conf`
#   scripts/slurm_cluster.sh stop DIR
#
# Everything lives in DIR: the munge key and socket, slurm.conf, state, spool, logs, and the
# pids. The daemons run in the foreground (-D) in the background of this shell and are
# stopped by their own pids (`scontrol shutdown`, then munged's pid), never by name. Needs
# Debian 12's munge, slurmctld, slurmd and slurm-client (`make test` installs them).
set -euo pipefail

cmd=${1:?start|stop}
dir=$(realpath -m "${2:?DIR}")

free_port() {
    python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

case "$cmd" in
start)
    mkdir -p "$dir"/{munge,state,spool,log}
    chmod 755 "$dir/munge"
    if [ ! -f "$dir/munge.key" ]; then
        dd if=/dev/urandom of="$dir/munge.key" bs=1024 count=1 status=none
        chmod 400 "$dir/munge.key"
    fi
    socket="$dir/munge/munge.socket.2"
    munged --force --foreground --key-file="$dir/munge.key" --socket="$socket" \
        --pid-file="$dir/munged.pid" --log-file="$dir/log/munged.log" \
        --seed-file="$dir/munge.seed" > "$dir/log/munged.out" 2>&1 &
    echo $! > "$dir/munged.bgpid"
    for _ in $(seq 50); do [ -S "$socket" ] && break; sleep 0.1; done
    node=$(slurmd -C | head -1 | sed -e 's/^NodeName=[^ ]*/NodeName=localhost/' -e 's/ RealMemory=[0-9]*//')
    cat > "$dir/slurm.conf" <<EOF
ClusterName=tampkit-test
SlurmctldHost=localhost
SlurmUser=$(id -un)
SlurmdUser=$(id -un)
SlurmctldPort=$(free_port)
SlurmdPort=$(free_port)
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
MailProg=/bin/true
SchedulerParameters=batch_sched_delay=0
DependencyParameters=kill_invalid_depend
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/log/jobcomp.txt
ReturnToService=2
MinJobAge=600
$node State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
    export SLURM_CONF="$dir/slurm.conf"
    slurmctld -D -f "$SLURM_CONF" > "$dir/log/slurmctld.out" 2>&1 &
    echo $! > "$dir/slurmctld.bgpid"
    slurmd -D -f "$SLURM_CONF" -N localhost > "$dir/log/slurmd.out" 2>&1 &
    echo $! > "$dir/slurmd.bgpid"
    for _ in $(seq 100); do
        state=$(sinfo -h -o %T 2>/dev/null || true)
        [ "$state" = idle ] && break
        sleep 0.1
    done
    if [ "$(sinfo -h -o %T 2>/dev/null || true)" != idle ]; then
        echo "the node did not come up; logs in $dir/log" >&2
        exit 1
    fi
    echo "export SLURM_CONF=$SLURM_CONF"
    ;;
stop)
    export SLURM_CONF="$dir/slurm.conf"
    scontrol shutdown > /dev/null 2>&1 || true
    for f in slurmctld slurmd; do
        if [ -f "$dir/$f.bgpid" ]; then
            pid=$(cat "$dir/$f.bgpid")
            for _ in $(seq 50); do kill -0 "$pid" 2> /dev/null || break; sleep 0.1; done
            kill "$pid" 2> /dev/null || true
        fi
    done
    if [ -f "$dir/munged.bgpid" ]; then kill "$(cat "$dir/munged.bgpid")" 2> /dev/null || true; fi
    ;;
*)
    echo "usage: $0 start|stop DIR" >&2
    exit 2
    ;;
esac
