# quadcloud scaled out on one Docker host (issue 12): Redis with AOF, two API replicas behind one
# published port each, two workers, one shared volume for inputs and results. The same image
# (docker/Dockerfile) runs every role.
#   docker build -f docker/Dockerfile -t quadcloud .
#   docker compose -f docker/compose.yaml up -d
#   curl -sS --data-binary @scan.ply 'http://127.0.0.1:8081/v1/jobs?target_faces=2000'
# Checked here without Docker by tests/deploy/check_deploy.py (Deploy.Compose); see the README's
# "Scale-out" section for what is tested and what is not.
name: quadcloud

x-quadcloud: &quadcloud
  image: quadcloud:latest
  restart: unless-stopped
  depends_on:
    redis:
      condition: service_healthy
  volumes:
    - store:/data
  environment: &env
    QUADCLOUD_REDIS_URL: redis://redis:6379/0
    QUADCLOUD_STORE_DIR: /data
    QUADCLOUD_DATA_DIR: /data
    QUADCLOUD_LEASE: "30"
    QUADCLOUD_GRACE: "30"
  stop_grace_period: 45s
  healthcheck:
    test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
    interval: 10s
    timeout: 3s
    retries: 3
    start_period: 10s

services:
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
    volumes:
      - redis:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api-1:
    <<: *quadcloud
    environment:
      <<: *env
      QUADCLOUD_ROLE: api
    ports:
      - "8081:8080"

  api-2:
    <<: *quadcloud
    environment:
      <<: *env
      QUADCLOUD_ROLE: api
    ports:
      - "8082:8080"

  worker-1:
    <<: *quadcloud
    environment:
      <<: *env
      QUADCLOUD_ROLE: worker
      QUADCLOUD_WORKERS: "1"

  worker-2:
    <<: *quadcloud
    environment:
      <<: *env
      QUADCLOUD_ROLE: worker
      QUADCLOUD_WORKERS: "1"

volumes:
  store: {}
  redis: {}
