#!/usr/bin/env bash
# A single-node SLURM cluster on this machine, for tests/test_slurm.py (and by hand):
#   sudo bash tests/slurm/start.sh        # then: sinfo, snakemake --profile workflow/profiles/slurm
#
# Installs Debian's slurmctld, slurmd, slurm-client, slurmdbd, munge and mariadb-server if a
# command is missing (apt-get; needs root), writes /etc/slurm/slurm.conf with the node's real
# CPUs and memory (`slurmd -C`), proctrack/linuxproc and task/none (no cgroups: it works in a
# container), accounting through slurmdbd into MariaDB (sacct, which the snakemake SLURM
# executor polls for job states, needs it), starts munged, mariadbd, slurmdbd, slurmctld and
# slurmd, and waits until `sinfo` shows the node idle.
#
# Idempotent: daemons already answering are left running; a configuration that changed is
# rewritten and the daemons reread it (`scontrol reconfigure`).
#
# Exit status: 0 the cluster is up; 3 the packages could not be installed (the message says
# why: no root, no apt-get, the install failed); 1 any other failure (the logs are named).
set -euo pipefail

CLUSTER=${GRANMOD_SLURM_CLUSTER:-granmod}
PARTITION=${GRANMOD_SLURM_PARTITION:-debug}
ACCOUNT=${GRANMOD_SLURM_ACCOUNT:-granmod}
DB_PASS=${GRANMOD_SLURM_DB_PASS:-granmod-slurmdbd}
LOG_DIR=/var/log/slurm
TIMEOUT=${GRANMOD_SLURM_TIMEOUT:-120}  # seconds to wait for each daemon

say() { echo "start.sh: $*" >&2; }
die() { say "$1"; exit "${2:-1}"; }

# ---------------------------------------------------------------- packages
if [[ $(id -u) != 0 ]] && sinfo -h -o '%T' 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
    say "not root, but a cluster answers: $(sinfo -h -o '%P %D %T' | head -n 1)"
    exit 0
fi
need=()
for cmd in slurmctld:slurmctld slurmd:slurmd sinfo:slurm-client sacct:slurm-client \
           slurmdbd:slurmdbd munged:munge mariadbd:mariadb-server; do
    command -v "${cmd%%:*}" >/dev/null 2>&1 || need+=("${cmd#*:}")
done
if ((${#need[@]})); then
    mapfile -t need < <(printf '%s\n' "${need[@]}" | sort -u)
    [[ $(id -u) == 0 ]] || die "cannot install ${need[*]}: not root" 3
    command -v apt-get >/dev/null 2>&1 || die "cannot install ${need[*]}: no apt-get" 3
    say "installing ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    if ! { apt-get update -q && apt-get install -y -q --no-install-recommends "${need[@]}"; } \
            >/tmp/granmod-slurm-apt.log 2>&1; then
        die "cannot install ${need[*]}: apt-get failed ($(tail -n 1 /tmp/granmod-slurm-apt.log))" 3
    fi
fi
[[ $(id -u) == 0 ]] || die "must run as root (starts munged, slurmctld, slurmd)" 3

wait_for() {  # wait_for <what> <log> <command...>: poll until the command succeeds
    local what=$1 log=$2 t=0
    shift 2
    until "$@" >/dev/null 2>&1; do
        ((t++ < TIMEOUT)) || die "$what did not come up within ${TIMEOUT} s; see $log"
        sleep 1
    done
}

write_if_changed() {  # write_if_changed <file> <mode> <owner>: stdin -> file; 0 if it changed
    local new
    new=$(cat)
    if [[ -f $1 ]] && [[ $(cat "$1") == "$new" ]]; then
        return 1
    fi
    printf '%s\n' "$new" >"$1"
    chmod "$2" "$1"
    chown "$3" "$1"
    return 0
}

mkdir -p /etc/slurm "$LOG_DIR" /var/lib/slurm/slurmctld /var/lib/slurm/slurmd /run/munge \
    /run/mysqld
chown slurm:slurm "$LOG_DIR" /var/lib/slurm/slurmctld /var/lib/slurm/slurmd
chown munge:munge /run/munge
chown mysql:mysql /run/mysqld

# ---------------------------------------------------------------- munge
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    if [[ ! -s /etc/munge/munge.key ]]; then
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
    say "starting munged"
    runuser -u munge -- /usr/sbin/munged --force
    wait_for munged /var/log/munge/munged.log sh -c 'munge -n | unmunge'
fi

# ---------------------------------------------------------------- MariaDB (accounting)
if ! mariadb-admin ping >/dev/null 2>&1; then
    if [[ ! -d /var/lib/mysql/mysql ]]; then
        mariadb-install-db --user=mysql --datadir=/var/lib/mysql >/dev/null
    fi
    say "starting mariadbd"
    (setsid /usr/sbin/mariadbd --user=mysql --datadir=/var/lib/mysql \
        --socket=/run/mysqld/mysqld.sock --bind-address=127.0.0.1 \
        >>/var/log/granmod-mariadb.log 2>&1 &)
    wait_for mariadbd /var/log/granmod-mariadb.log mariadb-admin ping
fi
mariadb -u root <<SQL
CREATE DATABASE IF NOT EXISTS slurm_acct_db;
CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY '${DB_PASS}';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';
SQL

# ---------------------------------------------------------------- configuration
host=$(hostname -s)
node=$(slurmd -C | head -n 1)  # NodeName=<host> CPUs=.. Boards=.. ... RealMemory=..
[[ $node == NodeName=* ]] || die "slurmd -C did not describe the node: $node"
node=${node/NodeName=* CPUs/NodeName=$host CPUs}

changed=0
write_if_changed /etc/slurm/slurmdbd.conf 600 slurm:slurm <<EOF && changed=1 || true
# written by granmod tests/slurm/start.sh
AuthType=auth/munge
DbdHost=localhost
SlurmUser=slurm
LogFile=$LOG_DIR/slurmdbd.log
PidFile=/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=localhost
StorageUser=slurm
StoragePass=$DB_PASS
StorageLoc=slurm_acct_db
EOF

write_if_changed /etc/slurm/slurm.conf 644 root:root <<EOF && changed=1 || true
# written by granmod tests/slurm/start.sh: one node, no cgroups (works in a container)
ClusterName=$CLUSTER
SlurmctldHost=$host
AuthType=auth/munge
SlurmUser=slurm
SlurmdUser=root
StateSaveLocation=/var/lib/slurm/slurmctld
SlurmdSpoolDir=/var/lib/slurm/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=$LOG_DIR/slurmctld.log
SlurmdLogFile=$LOG_DIR/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=5
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
JobCompType=jobcomp/none
InactiveLimit=0
KillWait=30
MinJobAge=300
SlurmctldTimeout=120
SlurmdTimeout=300
Waittime=0
$node State=UNKNOWN
PartitionName=$PARTITION Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF

# ---------------------------------------------------------------- slurmdbd, slurmctld, slurmd
if ! sacctmgr -n list cluster >/dev/null 2>&1; then
    say "starting slurmdbd"
    /usr/sbin/slurmdbd
    wait_for slurmdbd "$LOG_DIR/slurmdbd.log" sacctmgr -n list cluster
fi
if ! sacctmgr -n -P list cluster format=cluster | grep -qx "$CLUSTER"; then
    sacctmgr -i add cluster "$CLUSTER" >/dev/null
fi
# an account with this user in it, as on a real cluster (sbatch --account, sacct by account)
if ! sacctmgr -n -P show user "$(id -un)" format=defaultaccount | grep -qx "$ACCOUNT"; then
    sacctmgr -i add account "$ACCOUNT" cluster="$CLUSTER" >/dev/null 2>&1 || true
    sacctmgr -i add user "$(id -un)" account="$ACCOUNT" defaultaccount="$ACCOUNT" \
        cluster="$CLUSTER" >/dev/null
fi

if scontrol ping 2>/dev/null | grep -q UP; then
    if ((changed)); then
        say "configuration changed: scontrol reconfigure"
        scontrol reconfigure
    fi
else
    say "starting slurmctld"
    /usr/sbin/slurmctld
    wait_for slurmctld "$LOG_DIR/slurmctld.log" sh -c 'scontrol ping | grep -q UP'
fi
if [[ ! -f /run/slurmd.pid ]] || ! kill -0 "$(cat /run/slurmd.pid)" 2>/dev/null; then
    say "starting slurmd"
    /usr/sbin/slurmd
fi

node_idle() {
    local state
    state=$(sinfo -h -n "$host" -o '%T' 2>/dev/null | head -n 1)
    case $state in
        idle|mixed|allocated) return 0 ;;
        down*|drain*|fail*) scontrol update nodename="$host" state=resume >/dev/null 2>&1 ;;
    esac
    return 1
}
wait_for "node $host idle" "$LOG_DIR/slurmd.log" node_idle
say "cluster $CLUSTER up: $(sinfo -h -o '%P %D %T %c CPUs %m MB' | head -n 1)"
