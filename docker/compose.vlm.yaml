# Override: t2g captions image frames with the Ollama service of the "vlm" profile.
#
#   docker compose -f docker/compose.yaml -f docker/compose.vlm.yaml --profile vlm up -d --build
#   docker compose -f docker/compose.yaml -f docker/compose.vlm.yaml --profile vlm exec ollama ollama pull llava
#
# (A profile can add services but not change another service's settings, hence this file.)
services:
  t2g:
    environment:
      - T2G_VLM__BASE_URL=http://ollama:11434/v1
      - T2G_VLM__MODEL=${T2G_VLM_MODEL:-llava}
      # A CPU-only Ollama may take a minute per frame: longer budgets for one caption and
      # for one request.
      - T2G_VLM__TIMEOUT_MS=120000
      - T2G_SERVER__REQUEST_TIMEOUT_MS=300000
    depends_on:
      - ollama
