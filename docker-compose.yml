# A deployment for runs spanning machines: one Zenoh router that everything connects to, the
# benchmark generated once into a volume, and one ecmsim server. Training jobs on any machine
# reach the server through the router:
#   docker compose up -d
#   illc train --algo illc --preset cpu --server tcp/<this-host>:7447 --out runs/a
# More servers (other scene sets, GPUs) join with their own --namespace and the same --connect.
# The topology is tested without Docker by ecmsim/tests/server_router.rs (two servers, clients
# that know only the router, liveliness through it). TLS and passwords: protocol/PROTOCOL.md §6.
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
    # Generates the 95 scenes once (deterministic per seed); later `up`s find them in the volume.
    entrypoint: ["sh", "-c"]
    command:
      - "[ -f /scenes/benchmark/manifest.toml ] || ecmsim scenes generate --count 95 --test 15 --seed 0 --out /scenes/benchmark"
    volumes: ["scenes:/scenes"]

  server:
    image: ecmsim:latest
    depends_on:
      router: {condition: service_started}
      benchmark: {condition: service_completed_successfully}
    # Shared memory does not cross containers: replies travel over TCP through the router.
    command: ["serve", "--scenes", "/scenes/benchmark", "--renderer", "auto",
              "--listen", "tcp/0.0.0.0:7448", "--connect", "tcp/router:7447", "--shm-pool-mib", "0"]
    volumes: ["scenes:/scenes:ro"]
    restart: unless-stopped

volumes:
  scenes: {}
