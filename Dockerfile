FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml requirements.lock README.md alembic.ini ./
COPY backend backend
COPY sim sim
COPY agents agents
COPY frontend frontend
COPY migrations migrations
RUN pip install --no-cache-dir -c requirements.lock .
ENV ASKLOOP_HOST=0.0.0.0 ASKLOOP_PORT=8000 MUJOCO_GL=egl
EXPOSE 8000
CMD ["askloop", "serve"]
