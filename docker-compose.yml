# A study that outgrows one process: two app processes behind nginx (deploy/nginx.conf, WebSockets passed
# through), one PostgreSQL 15. `ASKLOOP_RESEARCHER_TOKEN=$(python3 -c "import secrets; print(secrets.token_urlsafe(32))")
# docker compose up` (needs a Docker engine), then http://localhost:8000/?token=<that token>. Both processes need the
# same researcher token, and one listening beyond loopback refuses a weak one: compose asks for it.
x-app: &app
  build: .
  environment:
    ASKLOOP_DATABASE_URL: postgresql+psycopg://askloop:askloop@db:5432/askloop
    ASKLOOP_ENVIRONMENT: ${ASKLOOP_ENVIRONMENT:-development}
    ASKLOOP_RESEARCHER_TOKEN: ${ASKLOOP_RESEARCHER_TOKEN:?set ASKLOOP_RESEARCHER_TOKEN to a random token of 16 characters or more}
    # Only the proxy reaches the apps: its X-Forwarded-For names the client (sign-in attempts are counted per client).
    FORWARDED_ALLOW_IPS: "*"
  healthcheck:
    test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
    interval: 2s
    retries: 30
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
  app1:
    <<: *app
    depends_on:
      db:
        condition: service_healthy
  app2:  # started once app1 has migrated the database
    <<: *app
    depends_on:
      app1:
        condition: service_healthy
  proxy:
    image: nginx:1.27
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8000:8000"
    depends_on:
      app1:
        condition: service_healthy
      app2:
        condition: service_healthy
volumes:
  askloop-db:
