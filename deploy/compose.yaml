# The door project (deploy/door.yaml) as containers of the one Loom image: `podman-compose up -d` here.
# Before: deploy/build-image.sh (the image), deploy/certs.sh (the certificates, mounted as secrets, and the token
# store's folder secrets/tokens/, mounted as it is: a token created or revoked while the stack runs counts at
# once). Then from the host, with a token of deploy/door.yaml's security folder (`loom token create ci --role
# admin --project deploy/door.yaml`):
#   LOOM_SOLVER=127.0.0.1:50052 LOOM_TLS_CA=deploy/secrets/ca.crt LOOM_TOKEN=... loom run scenarios/b_pillar.yaml
# Ports on loopback: the solver's token port (LOOM_SOLVER_PORT, 50052), its mutual-TLS port for certificate
# holders (LOOM_SOLVER_TLS_PORT, 50051), its plaintext health port (LOOM_SOLVER_HEALTH_PORT, 50081).
# Nothing else is published: the models are reached only on the network `door`, by their service names.
name: ${LOOM_COMPOSE_NAME:-loom-door}

x-model: &model
  image: ${LOOM_IMAGE:-localhost/loom:dev}
  restart: always
  networks: [door]
  volumes:
    - ./door.yaml:/etc/loom/project.yaml:ro

services:
  form:
    <<: *model
    # the lattice of examples/door/project.yaml (3 node rows: sill, beltline, roof rail), which genes.yaml moves
    command: [python, -m, loom.services.model_host, --model, "loom.models.form:DoorForm", --name, form, --port, "50071",
              --options, '{"lattice_shape": [5, 2, 3]}']
    environment: {LOOM_TLS_CERT: /run/secrets/form.crt, LOOM_TLS_KEY: /run/secrets/form.key, LOOM_TLS_CA: /run/secrets/ca.crt}
    secrets: [ca.crt, form.crt, form.key]
  glass:
    <<: *model
    deploy: {mode: replicated, replicas: 2}   # CadQuery holds the GIL: two containers build side by side, one DNS name
    command: [python, -m, loom.services.model_host, --model, "loom.models.glass:GlassSubsystem", --name, glass, --port, "50071"]
    environment: {LOOM_TLS_CERT: /run/secrets/glass.crt, LOOM_TLS_KEY: /run/secrets/glass.key, LOOM_TLS_CA: /run/secrets/ca.crt}
    secrets: [ca.crt, glass.crt, glass.key]
  cost:
    <<: *model
    command: [python, -m, loom.services.model_host, --model, "loom.models.cost:DoorGlassCost", --name, cost, --port, "50071"]
    environment: {LOOM_TLS_CERT: /run/secrets/cost.crt, LOOM_TLS_KEY: /run/secrets/cost.key, LOOM_TLS_CA: /run/secrets/ca.crt}
    secrets: [ca.crt, cost.crt, cost.key]
  ergonomics:
    <<: *model
    command: [python, -m, loom.services.model_host, --model, "loom.models.ergonomics:Ergonomics", --name, ergonomics, --port, "50071"]
    environment: {LOOM_TLS_CERT: /run/secrets/ergonomics.crt, LOOM_TLS_KEY: /run/secrets/ergonomics.key, LOOM_TLS_CA: /run/secrets/ca.crt}
    secrets: [ca.crt, ergonomics.crt, ergonomics.key]
  solver:
    <<: *model
    command: [python, -m, loom.services.solver, /etc/loom/project.yaml, --port, "50051", --token-port, "50052"]
    environment:
      LOOM_STATE_DIR: /var/lib/loom
      LOOM_TLS_CERT: /run/secrets/solver.crt
      LOOM_TLS_KEY: /run/secrets/solver.key
      LOOM_TLS_CA: /run/secrets/ca.crt
      LOOM_TOKENS: /run/loom/tokens/tokens.json
    secrets: [ca.crt, solver.crt, solver.key]
    volumes:
      - ./door.yaml:/etc/loom/project.yaml:ro
      - ./secrets/tokens:/run/loom/tokens:ro
      - journal:/var/lib/loom
    ports:
      - "127.0.0.1:${LOOM_SOLVER_PORT:-50052}:50052"
      - "127.0.0.1:${LOOM_SOLVER_TLS_PORT:-50051}:50051"
      - "127.0.0.1:${LOOM_SOLVER_HEALTH_PORT:-50081}:8081"
    depends_on: [form, glass, cost, ergonomics]
  evolution:
    <<: *model
    command: [python, -m, loom.services.evolution, --solver, "solver:50051", --project, /etc/loom/project.yaml,
              --port, "50061", --token-port, "50062", --state-dir, /home/loom/evolution]
    environment:
      LOOM_TLS_CERT: /run/secrets/evolution.crt
      LOOM_TLS_KEY: /run/secrets/evolution.key
      LOOM_TLS_CA: /run/secrets/ca.crt
      LOOM_TOKENS: /run/loom/tokens/tokens.json
    secrets: [ca.crt, evolution.crt, evolution.key]
    volumes:
      - ./door.yaml:/etc/loom/project.yaml:ro
      - ./secrets/tokens:/run/loom/tokens:ro
    depends_on: [solver]

networks:
  door: {}

volumes:
  journal: {}

secrets:
  ca.crt: {file: ./secrets/ca.crt}
  solver.crt: {file: ./secrets/certs/solver.crt}
  solver.key: {file: ./secrets/certs/solver.key}
  form.crt: {file: ./secrets/certs/form.crt}
  form.key: {file: ./secrets/certs/form.key}
  glass.crt: {file: ./secrets/certs/glass.crt}
  glass.key: {file: ./secrets/certs/glass.key}
  cost.crt: {file: ./secrets/certs/cost.crt}
  cost.key: {file: ./secrets/certs/cost.key}
  ergonomics.crt: {file: ./secrets/certs/ergonomics.crt}
  ergonomics.key: {file: ./secrets/certs/ergonomics.key}
  evolution.crt: {file: ./secrets/certs/evolution.crt}
  evolution.key: {file: ./secrets/certs/evolution.key}
