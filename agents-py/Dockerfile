# The trainer image of docker-compose.yml: agents-py (the `illc` command) with its pinned
# dependencies. Built from this folder: docker build -t ecmsim-agents agents-py
FROM python:3.11-slim-bookworm
WORKDIR /agents
COPY pyproject.toml constraints.txt README.md ./
COPY src src
# /runs is the compose file's volume of runs: owned by the user that writes them.
RUN pip install --no-cache-dir -c constraints.txt . \
 && useradd --create-home trainer && mkdir /runs && chown trainer /runs
USER trainer
ENTRYPOINT ["illc"]
