#!/usr/bin/env bash
# Scale-out on loopback: Debian's PostgreSQL, 2–3 `t2g serve` replicas sharing it, and
# Debian's HAProxy in front, health-checking /readyz (the topology of
# docker/compose.scale.yaml, for machines without a container engine).
#
#   scripts/scale-demo.sh                   # starts it all, imports the demo traversal
#                                           # through the balancer, measures the follow
#                                           # latency between two replicas, stops
#   T2G_SCALE_HOLD=1 scripts/scale-demo.sh  # ... and keeps it running until Ctrl-C
#   T2G_SCALE_REPLICAS=3                    # replicas (default 2)
#   T2G_SCALE_WRITES=200                    # writes timed for the follow latency (100)
#   T2G_BIN=target/release/t2g              # the binary (default: built in release)
#
# Ports: the balancer on T2G_SCALE_PORT (18080), replicas on the next ones, PostgreSQL on
# T2G_SCALE_PG_PORT (15432). Needs root to run PostgreSQL as the postgres user; installs
# postgresql and haproxy with apt when missing. Everything is stopped and removed at exit.
set -euo pipefail
cd "$(dirname "$0")/.."
replicas=${T2G_SCALE_REPLICAS:-2}
writes=${T2G_SCALE_WRITES:-100}
lb_port=${T2G_SCALE_PORT:-18080}
pg_port=${T2G_SCALE_PG_PORT:-15432}

need() {
  if ! eval "$1" >/dev/null 2>&1; then
    [ "$(id -u)" -eq 0 ] || { echo "scale-demo: needs $2 (apt-get install $2) or root" >&2; exit 1; }
    apt-get install -y -q --no-install-recommends "$2" >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends "$2" >/dev/null; }
  fi
}
need 'ls /usr/lib/postgresql/*/bin/initdb' postgresql
need 'command -v haproxy' haproxy
[ "$(id -u)" -eq 0 ] || { echo "scale-demo: run as root (PostgreSQL runs as the postgres user)" >&2; exit 1; }
pgbin=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)

if [ -n "${T2G_BIN:-}" ]; then
  bin=$T2G_BIN
else
  cargo build --release --locked --bin t2g
  bin=target/release/t2g
fi
scripts/setup-models.sh >/dev/null

dir=$(mktemp -d /tmp/t2g-scale.XXXXXX)
chown postgres: "$dir"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$dir"
}
trap cleanup EXIT INT TERM

echo "scale-demo: PostgreSQL on 127.0.0.1:$pg_port"
echo secret >"$dir/pw" && chown postgres: "$dir/pw"
runuser -u postgres -- "$pgbin/initdb" -D "$dir/pg" -U postgres --auth=scram-sha-256 \
  --pwfile="$dir/pw" --locale=C --encoding=UTF8 --no-sync >/dev/null
runuser -u postgres -- "$pgbin/postgres" -D "$dir/pg" -c listen_addresses=127.0.0.1 \
  -c port="$pg_port" -c unix_socket_directories="$dir" >"$dir/pg.log" 2>&1 &
pids+=($!)
for _ in $(seq 1 100); do "$pgbin/pg_isready" -q -h 127.0.0.1 -p "$pg_port" && break; sleep 0.1; done
PGPASSWORD=secret "$pgbin/psql" -q -h 127.0.0.1 -p "$pg_port" -U postgres -c "CREATE DATABASE t2g"
url="postgres://postgres:secret@127.0.0.1:$pg_port/t2g"

backends=""
for i in $(seq 1 "$replicas"); do
  port=$((lb_port + i))
  mkdir -p "$dir/replica-$i"
  T2G_STORE__URL=$url T2G_LOG=warn "$bin" serve --addr "127.0.0.1:$port" \
    --data-dir "$dir/replica-$i" 2>"$dir/replica-$i.log" &
  pids+=($!)
  backends+="    server replica-$i 127.0.0.1:$port check inter 500ms fall 2 rise 1"$'\n'
done
for i in $(seq 1 "$replicas"); do
  port=$((lb_port + i))
  for _ in $(seq 1 600); do
    curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break
    sleep 0.2
  done
  curl -sf "http://127.0.0.1:$port/readyz" >/dev/null ||
    { echo "scale-demo: replica $i not ready" >&2; tail -n 20 "$dir/replica-$i.log" >&2; exit 1; }
done

cat >"$dir/haproxy.cfg" <<CFG
global
    maxconn 4096
defaults
    mode http
    timeout connect 2s
    timeout client 60s
    timeout server 60s
    retries 2
    option redispatch
frontend t2g
    bind 127.0.0.1:$lb_port
    default_backend replicas
backend replicas
    balance roundrobin
    option httpchk GET /readyz
    http-check expect status 200
$backends
CFG
haproxy -f "$dir/haproxy.cfg" -db >"$dir/haproxy.log" 2>&1 &
pids+=($!)
for _ in $(seq 1 100); do curl -sf "http://127.0.0.1:$lb_port/readyz" >/dev/null && break; sleep 0.1; done
echo "scale-demo: $replicas replicas behind http://127.0.0.1:$lb_port"

# The demo traversal (summer) through the balancer (any replica takes it), then every replica has it.
job=$(curl -sf -X POST "http://127.0.0.1:$lb_port/imports?traversal=demo" \
  -H 'content-type: application/x-ndjson' --data-binary @docs/examples/demo-summer.jsonl |
  python3 -c 'import json,sys; print(json.load(sys.stdin)["job_id"])')
for _ in $(seq 1 600); do
  status=$(curl -sf "http://127.0.0.1:$lb_port/imports/$job" | python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])' || true)
  [ "$status" = succeeded ] && break
  sleep 0.2
done
[ "$status" = succeeded ] || { echo "scale-demo: import $job: $status" >&2; exit 1; }
# Each replica has the places: the one that imported them at once, the others once they
# have followed the change log.
for i in $(seq 1 "$replicas"); do
  for _ in $(seq 1 300); do
    ready=$(curl -sf "http://127.0.0.1:$((lb_port + i))/readyz" || true)
    case $ready in *'"behind":0}'*) break ;; esac
    sleep 0.1
  done
  echo "scale-demo: replica $i: $ready"
done

echo "scale-demo: follow latency, $writes writes through replica 1, seen by replica 2:"
python3 scripts/follow_latency.py "http://127.0.0.1:$((lb_port + 1))" "http://127.0.0.1:$((lb_port + 2))" "$writes"

if [ -n "${T2G_SCALE_HOLD:-}" ]; then
  echo "scale-demo: running; Ctrl-C stops it all"
  wait
fi
