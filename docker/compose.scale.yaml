# Text2Graph VPR scaled out: PostgreSQL as the shared store, three t2g replicas that follow
# each other's writes, and HAProxy in front (health-checked on /readyz). The same topology
# runs without a container engine as scripts/scale-demo.sh (tested in CI).
#
#   T2G_PG_PASSWORD=... docker compose -f docker/compose.scale.yaml up -d --build
#   curl http://127.0.0.1:8080/readyz        # through the balancer
name: text2graph-vpr-scale

x-replica: &replica
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: text2graph-vpr:latest
  platform: linux/amd64
  environment:
    - T2G_STORE__URL=postgres://t2g:${T2G_PG_PASSWORD:?set T2G_PG_PASSWORD}@postgres:5432/t2g
    # Passed through only when set in the shell (an empty value would be a key to send).
    - T2G_AUTH__ADMIN_KEY
    - T2G_AUTH__READ_KEY
    - T2G_LOG
  depends_on:
    postgres:
      condition: service_healthy
  restart: unless-stopped
  healthcheck:
    test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/readyz"]
    interval: 10s
    timeout: 5s
    start_period: 60s
    retries: 3

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: t2g
      POSTGRES_PASSWORD: ${T2G_PG_PASSWORD:?set T2G_PG_PASSWORD}
      POSTGRES_DB: t2g
    volumes:
      - pg-data:/var/lib/postgresql/data
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "t2g", "-d", "t2g"]
      interval: 5s
      timeout: 5s
      retries: 10

  t2g-1: *replica
  t2g-2: *replica
  t2g-3: *replica

  balancer:
    image: haproxy:2.8
    ports:
      - "${T2G_PORT:-8080}:8080"
    volumes:
      - ./haproxy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    depends_on:
      - t2g-1
      - t2g-2
      - t2g-3
    restart: unless-stopped

volumes:
  pg-data:
