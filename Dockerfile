# The `ecmsim` binary (server, router, scene generator) for docker-compose.yml.
#   docker build -t ecmsim .
FROM rust:1.90-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock rustfmt.toml ./
COPY protocol protocol
COPY ecmsim ecmsim
RUN cargo build --release --locked -p ecmsim && cp target/release/ecmsim /usr/local/bin/ecmsim

FROM debian:bookworm-slim
# lavapipe, so that `--renderer gpu` also works on hosts without a GPU; the CPU renderer needs nothing.
RUN apt-get update \
 && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /usr/local/bin/ecmsim /usr/local/bin/ecmsim
ENTRYPOINT ["ecmsim"]
