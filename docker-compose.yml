# Several SENS studio replicas behind nginx, which sends every member of a room (the
# ?session= id) to the same replica; study recordings go to PostgreSQL.
#   docker compose up --build     then open http://localhost:8080/
# Scale by adding replicas here and to deploy/nginx.conf (see docs/deployment.md).
x-replica: &replica
  build: .
  restart: unless-stopped
  stop_grace_period: 20s
  environment: &env
    SENS_DATABASE: postgresql://sens:sens@postgres:5432/sens
    SENS_THREADS: "2"
  depends_on:
    postgres:
      condition: service_healthy

services:
  postgres:
    image: postgres:16-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: sens
      POSTGRES_PASSWORD: sens
      POSTGRES_DB: sens
    volumes:
      - recordings:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "sens"]
      interval: 5s
      retries: 20

  sens-1:
    <<: *replica
    environment:
      <<: *env
      SENS_REPLICA: sens-1

  sens-2:
    <<: *replica
    environment:
      <<: *env
      SENS_REPLICA: sens-2

  router:
    image: nginx:1.27-bookworm
    restart: unless-stopped
    ports:
      - "8080:80"
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/conf.d/default.conf:ro
    depends_on:
      - sens-1
      - sens-2

volumes:
  recordings:
