# The app and PostgreSQL 15. `docker compose up` (needs a Docker engine), then http://localhost:8000
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: askloop
      POSTGRES_PASSWORD: askloop
      POSTGRES_DB: askloop
    volumes:
      - askloop-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U askloop"]
      interval: 2s
      retries: 15
  app:
    build: .
    environment:
      ASKLOOP_DATABASE_URL: postgresql+psycopg://askloop:askloop@db:5432/askloop
      ASKLOOP_ENVIRONMENT: ${ASKLOOP_ENVIRONMENT:-development}
      ASKLOOP_RESEARCHER_TOKEN: ${ASKLOOP_RESEARCHER_TOKEN:-askloop-dev-token}
    ports:
      - "8000:8000"
    depends_on:
      db:
        condition: service_healthy
volumes:
  askloop-db:
