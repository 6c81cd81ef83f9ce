# A deployment for runs spanning machines: one Zenoh router that everything connects to, the
# benchmark v2 generated once into a volume, two ecmsim servers hosting it, and a trainer that
# runs the main job's training against both (its rollouts spread over every server behind the
# router; demonstrations and validation from one of them):
#   docker compose up -d            # or docker-compose (Debian's 1.29); the run lands in the runs volume
#   ecmsim servers --connect tcp/<this-host>:7447          # what the router sees
# Jobs on other machines join the same way: illc train --server tcp/<this-host>:7447 ...
# More servers (other hosts, GPUs) connect to the router with their own --namespace; servers whose
# splits have other digests are refused by the pool. Ports: 7447 the router (the only one a
# remote job needs). TLS and passwords: protocol/PROTOCOL.md §6 (a --config file on every side).
# The topology is tested without Docker: ecmsim/tests/server_router.rs, agents-py/tests/test_pool.py;
# scripts/test.sh validates this file with `docker-compose config`.
services:
  router:
    build: .
    image: ecmsim:latest
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
    restart: unless-stopped

  benchmark:
    image: ecmsim:latest
    depends_on: [router]
    # The main job's benchmark (195 scenes: 80 train, 15 test, 100 test-large), generated once
    # (deterministic per seed); later `up`s find it in the volume.
    entrypoint: ["sh", "-c"]
    command:
      - "[ -f /scenes/benchmark/manifest.toml ] || ecmsim scenes generate --count 195 --test 15 --test-large 100 --val 20 --seed 0 --out /scenes/benchmark"
    volumes: ["scenes:/scenes"]

  server-a: &server
    image: ecmsim:latest
    depends_on:
      router: {condition: service_started}
      benchmark: {condition: service_completed_successfully}
    # Shared memory does not cross containers: replies travel over TCP through the router.
    command: ["serve", "--scenes", "/scenes/benchmark", "--renderer", "auto", "--namespace", "a",
              "--listen", "tcp/0.0.0.0:7448", "--connect", "tcp/router:7447", "--shm-pool-mib", "0"]
    volumes: ["scenes:/scenes:ro"]
    # Healthy once the server answers on its own port (its liveliness token is up).
    healthcheck:
      test: ["CMD", "ecmsim", "servers", "--connect", "tcp/127.0.0.1:7448", "--min", "1"]
      interval: 10s
      timeout: 10s
      retries: 30
    restart: unless-stopped

  server-b:
    <<: *server
    command: ["serve", "--scenes", "/scenes/benchmark", "--renderer", "auto", "--namespace", "b",
              "--listen", "tcp/0.0.0.0:7448", "--connect", "tcp/router:7447", "--shm-pool-mib", "0"]

  trainer:
    build: ./agents-py
    image: ecmsim-agents:latest
    depends_on:
      server-a: {condition: service_healthy}
      server-b: {condition: service_healthy}
    command: ["train", "--algo", "illc", "--preset", "cpu", "--seed", "0",
              "--server", "tcp/router:7447", "--out", "/runs/illc-cpu-seed0"]
    environment:
      TQDM_DISABLE: "1"
    volumes: ["runs:/runs"]
    restart: "no"

volumes:
  scenes: {}
  runs: {}
