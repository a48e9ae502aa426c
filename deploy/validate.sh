#!/usr/bin/env bash
# Checks the deployment files without Docker or a cluster:
# - deploy/k8s/*.yaml against the Kubernetes API schemas (PyPI kubernetes-validate, strict:
#   unknown fields are errors), for the oldest and newest versions it knows here;
# - deploy/compose.yaml with the compose-spec bindings (PyPI compose-spec: the Compose
#   Specification's parser, strict about unknown keys), after `${VAR:-default}` interpolation
#   as `docker compose config` would do it;
# - the HAProxy configuration (haproxy -c) as compose and as local-cluster.sh assemble it.
# The Python packages go into a virtual environment under ${TMPDIR:-/tmp}.
set -euo pipefail
cd "$(dirname "$0")/.."

venv="${TMPDIR:-/tmp}/cmm-deploy-venv"
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q kubernetes-validate==1.37.0 compose-spec==0.2.1 pyyaml
fi
if ! command -v haproxy >/dev/null 2>&1; then
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq haproxy >/dev/null
fi

manifests=(deploy/k8s/pvc.yaml deploy/k8s/deployment.yaml deploy/k8s/service.yaml
    deploy/k8s/hpa.yaml deploy/k8s/pdb.yaml)
for version in 1.29.0 1.37.0; do
    "$venv/bin/kubernetes-validate" --strict --quiet -k "$version" "${manifests[@]}"
    echo "k8s manifests: valid for Kubernetes $version (strict)"
done
"$venv/bin/python" - deploy/k8s/kustomization.yaml <<'EOF'
import sys, yaml
doc = yaml.safe_load(open(sys.argv[1]))
missing = [r for r in doc["resources"] if not __import__("os").path.exists("deploy/k8s/" + r)]
assert doc["kind"] == "Kustomization" and not missing, missing
print("kustomization.yaml: lists", len(doc["resources"]), "files, all present")
EOF

"$venv/bin/python" - deploy/compose.yaml <<'EOF'
import re, sys, compose_spec
text = open(sys.argv[1]).read()
text = re.sub(r"\$\{([A-Z_]+):-([^}]*)\}", r"\2", text)
compose = compose_spec.PyCompose.from_yaml(text)
print("compose.yaml: valid compose-spec, services", ", ".join(compose.service_names()))
EOF

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
printf 'backend cmm\n    server replica1 127.0.0.1:8081 check\n' >"$tmp/backend.cfg"
for backend in deploy/haproxy/backend-compose.cfg "$tmp/backend.cfg"; do
    CMM_LB_BIND=127.0.0.1:8080 CMM_LB_SOCKET="$tmp/haproxy.sock" \
        haproxy -c -q -f deploy/haproxy/common.cfg -f "$backend"
done
echo "haproxy: common.cfg valid with the compose backend and a local-cluster backend"
