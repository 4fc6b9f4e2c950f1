# The project's image: every process of a fleet (router, plant, agents, logger) runs
# from it with `flotilla <command>`.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY agents ./agents
COPY sim ./sim
COPY net ./net
RUN pip install --no-cache-dir .
ENTRYPOINT ["flotilla"]
