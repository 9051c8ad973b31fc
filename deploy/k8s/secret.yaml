# The two tokens: clients (irl) present the first, workers the second; a
# worker token cannot submit or read jobs. Replace both values (16+
# characters, different), e.g.
#   kubectl -n irl create secret generic irl-tokens \
#     --from-literal=client-token="$(openssl rand -hex 24)" \
#     --from-literal=worker-token="$(openssl rand -hex 24)"
# and drop this file from kustomization.yaml.
apiVersion: v1
kind: Secret
metadata:
  name: irl-tokens
  namespace: irl
  labels:
    app.kubernetes.io/part-of: irl
type: Opaque
stringData:
  client-token: replace-me-client-token-0000000000
  worker-token: replace-me-worker-token-0000000000
