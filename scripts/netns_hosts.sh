#!/usr/bin/env bash
# Two "hosts" on this one machine, for runs across a real, shaped link: network namespaces NAME0 and NAME1 joined
# by a veth pair (NAME-v0 10.231.0.1/30 in NAME0, NAME-v1 10.231.0.2/30 in NAME1), the link shaped both ways by a
# token bucket (tc tbf; this kernel has no netem). The addresses exist only inside the two namespaces and go
# with them. Needs root.
#
#   netns_hosts.sh up NAME RATE              create (or re-create) them, RATE as tc says it: 1gbit, 10gbit
#   netns_hosts.sh shape NAME RATE           shape the existing link to RATE
#   netns_hosts.sh exec NAME HOST CORE CMD…  run CMD on host HOST (0 or 1), pinned to CPU core CORE, with
#                                            GLOO_SOCKET_IFNAME naming that host's end of the link
#   netns_hosts.sh address HOST              the address of host HOST
#   netns_hosts.sh sent NAME HOST            bytes host HOST has sent through the shaped link so far
#   netns_hosts.sh down NAME                 remove them (no error when they do not exist)
# Exit status 3: namespaces cannot be made here (not root, no ip or tc, no veth or tbf); the reason is printed.
set -euo pipefail

usage() { sed -n '2,14p' "$0" >&2; exit 2; }
cannot() { echo "netns_hosts: namespaces cannot be made here: $*" >&2; exit 3; }
address() { echo "10.231.0.$(($1 + 1))"; }

# tbf's bucket must hold what the kernel sends in one go (veth sends 64 KB segments) and a timer tick of
# traffic at 10 Gbit/s; its queue holds 5 ms of traffic. After an idle gap a full bucket (4 MB) passes at veth
# speed: over 1 Gbit/s that is 32 ms of traffic that a real link would take longer for.
shape() {
  local name=$1 rate=$2 host
  for host in 0 1; do
    tc -n "${name}${host}" qdisc replace dev "${name}-v${host}" root tbf rate "$rate" burst 4mb latency 5ms ||
      return 1
  done
}

down() {
  local host
  for host in 0 1; do ip netns delete "${1}${host}" 2>/dev/null || true; done
}

up() {
  local name=$1 rate=$2 host
  [ "$(id -u)" = 0 ] || cannot "not root"
  command -v ip >/dev/null || cannot "no ip command (iproute2)"
  command -v tc >/dev/null || cannot "no tc command (iproute2)"
  [ ${#name} -le 12 ] || { echo "netns_hosts: NAME must have at most 12 characters (interface names)" >&2; exit 2; }
  down "$name"
  trap 'down "$name"' EXIT  # whatever ends this before the set is complete removes what it made
  for host in 0 1; do ip netns add "${name}${host}" || cannot "ip netns add failed"; done
  ip link add "${name}-v0" netns "${name}0" type veth peer name "${name}-v1" netns "${name}1" ||
    cannot "no veth pair"
  for host in 0 1; do
    ip -n "${name}${host}" link set lo up
    ip -n "${name}${host}" addr add "$(address "$host")/30" dev "${name}-v${host}"
    ip -n "${name}${host}" link set "${name}-v${host}" up
  done
  shape "$name" "$rate" || cannot "tc tbf failed"
  trap - EXIT
}

[ $# -ge 1 ] || usage
case $1 in
  up) [ $# = 3 ] || usage; up "$2" "$3" ;;
  shape) [ $# = 3 ] || usage; shape "$2" "$3" ;;
  down) [ $# = 2 ] || usage; down "$2" ;;
  address) [ $# = 2 ] || usage; address "$2" ;;
  sent)
    [ $# = 3 ] || usage
    tc -s -n "${2}${3}" qdisc show dev "${2}-v${3}" | awk '$1 == "Sent" { print $2; exit }' ;;
  exec)
    [ $# -ge 5 ] || usage
    name=$2 host=$3 core=$4
    shift 4
    exec ip netns exec "${name}${host}" taskset -c "$core" env GLOO_SOCKET_IFNAME="${name}-v${host}" "$@" ;;
  *) usage ;;
esac
