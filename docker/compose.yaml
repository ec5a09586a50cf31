# Text2Graph VPR with Docker Compose (commands: docker/README.md).
#
#   docker compose -f docker/compose.yaml up -d --build        # t2g on http://127.0.0.1:8080
#
# Optional vision-language model for image frames: Ollama under the profile "vlm", wired to
# t2g by the override file docker/compose.vlm.yaml:
#
#   docker compose -f docker/compose.yaml -f docker/compose.vlm.yaml --profile vlm up -d --build
name: text2graph-vpr

services:
  t2g:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: text2graph-vpr:latest
    # The ONNX Runtime in the image is x86_64 (emulated on arm64 hosts).
    platform: linux/amd64
    ports:
      - "${T2G_PORT:-8080}:8080"
    environment:
      # API keys (optional). Passed through from the shell only when set there: t2g reads an
      # empty T2G_AUTH__* value as a key that must be sent (an empty string), not as "no key".
      #   T2G_AUTH__ADMIN_KEY=... T2G_AUTH__READ_KEY=... docker compose -f docker/compose.yaml up -d
      - T2G_AUTH__ADMIN_KEY
      - T2G_AUTH__READ_KEY
      # Key of a hosted VLM/LLM ([vlm] api_key_env), if any; unset = no Authorization header.
      - OPENAI_API_KEY
      # Log filter (the default: info,sqlx=warn,hnsw_rs=warn,ort=warn).
      - T2G_LOG
    volumes:
      - t2g-data:/var/lib/t2g
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/healthz"]
      interval: 30s
      timeout: 5s
      start_period: 30s
      retries: 3

  # A local vision-language model server (OpenAI-compatible /v1). Started only with
  # --profile vlm; t2g uses it only with docker/compose.vlm.yaml. Pull a model once:
  #   docker compose -f docker/compose.yaml --profile vlm exec ollama ollama pull llava
  ollama:
    image: ollama/ollama
    profiles: [vlm]
    ports:
      - "${OLLAMA_PORT:-11434}:11434"
    volumes:
      - ollama-models:/root/.ollama
    restart: unless-stopped
    # With an NVIDIA GPU and the container toolkit:
    # deploy:
    #   resources:
    #     reservations:
    #       devices:
    #         - driver: nvidia
    #           count: all
    #           capabilities: [gpu]

volumes:
  t2g-data:
  ollama-models:
