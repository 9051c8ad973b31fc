# Only workers and clients (pods labelled irl.dev/client: "true") reach the
# learner's gRPC port; only pods labelled irl.dev/metrics-scraper: "true"
# (Prometheus), in any namespace, reach the metrics ports. Kubelet probes
# are not subject to NetworkPolicy.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: irl-learner
  namespace: irl
  labels:
    app.kubernetes.io/part-of: irl
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: irl
      app.kubernetes.io/component: learner
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: irl
              app.kubernetes.io/component: worker
        - podSelector:
            matchLabels:
              irl.dev/client: "true"
      ports:
        - port: 50051
          protocol: TCP
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              irl.dev/metrics-scraper: "true"
      ports:
        - port: 9100
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: irl-worker
  namespace: irl
  labels:
    app.kubernetes.io/part-of: irl
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: irl
      app.kubernetes.io/component: worker
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              irl.dev/metrics-scraper: "true"
      ports:
        - port: 9101
          protocol: TCP
