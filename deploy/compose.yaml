# Shoal under Docker Compose. Two ways to run (deploy/README.md):
#
#   single node (default):  docker compose -f deploy/compose.yaml up -d
#     one `shoal` process (role `all`), SQLite store on the `shoal-data` volume, port 8080.
#
#   cluster (profile):      docker compose -f deploy/compose.yaml --profile cluster up -d \
#                             --scale shoal-worker=3 shoal-api shoal-worker
#     NATS JetStream + Postgres, API nodes that take requests and relay streams, workers that
#     step the simulations; the API on port 8081. Naming the two services leaves the
#     single-node `shoal` (which has no profile, so it is always enabled) stopped.
#
# Both need deploy/tokens.txt (copy tokens.example.txt; compose refuses to start without it).

name: shoal

# Shared by every Shoal container: one image, built from the repository root.
x-shoal: &shoal
  image: shoal:0.1.0
  build:
    context: ..
    dockerfile: Dockerfile
  secrets:
    - shoal_tokens
  restart: unless-stopped

# Token auth is on everywhere: the file is mounted as a secret, never baked into the image.
x-shoal-env: &shoal-env
  SHOAL_AUTH_TOKENS: /run/secrets/shoal_tokens
  RUST_LOG: info

# What the api and worker roles share: where the queue and the database are.
x-shoal-cluster-env: &shoal-cluster-env
  <<: *shoal-env
  SHOAL_NATS_URL: nats://nats:4222
  # Postgres is not published outside the compose network; set POSTGRES_PASSWORD (e.g. in
  # deploy/.env) for anything beyond a trial.
  SHOAL_DATABASE_URL: postgres://shoal:${POSTGRES_PASSWORD:-shoal-dev-only}@postgres:5432/shoal
  SHOAL_ACK_WAIT_S: "30"
  SHOAL_MAX_DELIVERIES: "3"

services:
  # ---- single node: everything in one process, the image's defaults (SHOAL_BIND,
  # SHOAL_DATA_DIR) plus auth.
  shoal:
    <<: *shoal
    environment:
      <<: *shoal-env
      SHOAL_ROLE: all
    ports:
      - "8080:8080"
    volumes:
      - shoal-data:/var/lib/shoal

  # ---- cluster
  nats:
    image: nats:2.10-alpine
    profiles: [cluster]
    # JetStream on, stored on the volume: accepted work survives a NATS restart.
    command: ["-js", "-sd", "/data"]
    volumes:
      - nats-data:/data
    restart: unless-stopped

  postgres:
    image: postgres:16-alpine
    profiles: [cluster]
    environment:
      POSTGRES_DB: shoal
      POSTGRES_USER: shoal
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-shoal-dev-only}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U shoal -d shoal"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  shoal-api:
    <<: *shoal
    profiles: [cluster]
    environment:
      <<: *shoal-cluster-env
      SHOAL_ROLE: api
    ports:
      - "8081:8080"
    depends_on:
      nats:
        condition: service_started
      postgres:
        condition: service_healthy

  # No published port: workers only take jobs from NATS (their 8080 serves /healthz, /readyz
  # and /metrics on the compose network).
  shoal-worker:
    <<: *shoal
    profiles: [cluster]
    environment:
      <<: *shoal-cluster-env
      SHOAL_ROLE: worker
    deploy:
      replicas: 2
    depends_on:
      nats:
        condition: service_started
      postgres:
        condition: service_healthy

volumes:
  shoal-data:
  nats-data:
  postgres-data:

secrets:
  # Relative to this file. Readable by uid 65532 inside the container (README: "Tokens").
  shoal_tokens:
    file: ./tokens.txt
