#!/usr/bin/env bash
# The compose stack's identities, made on the host with `loom certs`: the project CA (if there is none) and a
# certificate for the solver, every model and the evolution service, named as their compose services, in
# deploy/secrets/ (the security.dir of deploy/door.yaml). The files are handed to the image's user (uid 10001),
# which reads them as secrets; keys stay 0600.
set -euo pipefail
cd "$(dirname "$0")/.."
LOOM=${LOOM:-.venv/bin/loom}
DIR=${LOOM_DEPLOY_DIR:-deploy}   # the folder of door.yaml (and compose.yaml): tests make a copy elsewhere
PROJECT=$DIR/door.yaml
SECRETS=$DIR/secrets
[ -f "$SECRETS/ca.crt" ] || "$LOOM" certs init --project "$PROJECT"
for name in solver form glass cost ergonomics evolution; do
  [ -f "$SECRETS/certs/$name.crt" ] || "$LOOM" certs issue "$name" --project "$PROJECT"
done
# The token store in a folder of its own, secrets/tokens/, which the solver and the evolution service mount: a
# token created or revoked on the host (`loom token create ... --project`, through the link secrets/tokens.json)
# reaches them at once, and keeps the containers' user as its owner.
TOKENS=$SECRETS/tokens
mkdir -p "$TOKENS"
if [ -f "$SECRETS/tokens.json" ] && [ ! -L "$SECRETS/tokens.json" ]; then  # a store from before the folder
  mv "$SECRETS/tokens.json" "$TOKENS/tokens.json"
fi
[ -f "$TOKENS/tokens.json" ] || { (umask 077; echo '{"version": 1, "tokens": []}' > "$TOKENS/tokens.json"); }
[ -L "$SECRETS/tokens.json" ] || ln -s tokens/tokens.json "$SECRETS/tokens.json"
chmod 0700 "$TOKENS"
# only what the containers mount: the CA's key stays the host user's
chown "${LOOM_UID:-10001}:${LOOM_UID:-10001}" "$SECRETS"/ca.crt "$TOKENS" "$TOKENS"/tokens.json "$SECRETS"/certs/*
