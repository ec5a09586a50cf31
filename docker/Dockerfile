# Multi-stage build of the t2g binary. Build from the repository root:
#   docker build -f docker/Dockerfile -t text2graph-vpr .
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs* ./
COPY src src
COPY config config
COPY migrations migrations
COPY openapi openapi
COPY prompts prompts
COPY benches benches
RUN cargo build --release --locked --bin t2g

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home /var/lib/t2g t2g \
    && mkdir -p /var/lib/t2g && chown t2g /var/lib/t2g
COPY --from=build /src/target/release/t2g /usr/local/bin/t2g
COPY config /etc/t2g/config
COPY prompts /etc/t2g/prompts
USER t2g
WORKDIR /etc/t2g
ENTRYPOINT ["/usr/local/bin/t2g"]
CMD ["--help"]
