# Built from the wheel, as a user installs it: the first stage builds the wheel from the sources,
# the second installs it (with the locked dependencies) and nothing else of the source tree.
FROM python:3.11-slim AS wheel
WORKDIR /src
COPY pyproject.toml README.md ./
COPY backend backend
COPY sim sim
COPY agents agents
COPY frontend frontend
COPY migrations migrations
RUN pip wheel --no-cache-dir --no-deps --wheel-dir /dist .

FROM python:3.11-slim
COPY requirements.lock /tmp/requirements.lock
RUN --mount=type=bind,from=wheel,source=/dist,target=/dist \
    pip install --no-cache-dir -c /tmp/requirements.lock /dist/askloop-*.whl && rm /tmp/requirements.lock
RUN useradd --create-home askloop
USER askloop
# The default SQLite database (askloop.db) is written here; docker-compose.yml uses PostgreSQL instead.
WORKDIR /home/askloop
ENV ASKLOOP_HOST=0.0.0.0 ASKLOOP_PORT=8000 MUJOCO_GL=egl
EXPOSE 8000
CMD ["askloop", "serve"]
