# One learner and N workers on one host:
#   deploy/make-tokens.sh                       # deploy/secrets/{client,worker}-token
#   podman-compose -f deploy/compose.yaml up -d --scale worker=4   (or docker compose)
#   IRL_TOKEN=$(cat deploy/secrets/client-token) irl submit examples/gail-cartpole.toml
# The image is built by deploy/build-image.sh (localhost/irl:latest).
name: irl
services:
  server:
    image: localhost/irl:latest
    command:
      - irl-server
      - --listen=0.0.0.0:50051
      - --data-dir=/data
      - --client-token-file=/run/secrets/client_token
      - --worker-token-file=/run/secrets/worker_token
      - --metrics-listen=0.0.0.0:9100
      - --log-format=json
    ports:
      - "127.0.0.1:50051:50051"
      - "127.0.0.1:9100:9100"
    volumes:
      - irl-data:/data
    secrets:
      - client_token
      - worker_token
    healthcheck:
      test: ["CMD", "irl", "health", "--server", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 3s
      retries: 12
    # SIGTERM checkpoints every running job before the server exits.
    stop_grace_period: 60s
    restart: unless-stopped
  worker:
    image: localhost/irl:latest
    command:
      - irl-worker
      - --server=http://server:50051
      - --token-file=/run/secrets/worker_token
      - --slots=2
    secrets:
      - worker_token
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: 2
    restart: unless-stopped
secrets:
  client_token:
    file: ./secrets/client-token
  worker_token:
    file: ./secrets/worker-token
volumes:
  irl-data: {}
