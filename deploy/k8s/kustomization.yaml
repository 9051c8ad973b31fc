# kubectl apply -k deploy/k8s   (after replacing secret.yaml's tokens, or
# creating the secret yourself and removing it from this list)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: irl
resources:
  - namespace.yaml
  - secret.yaml
  - learner.yaml
  - service.yaml
  - workers.yaml
  - networkpolicy.yaml
  # - hpa.yaml
images:
  - name: irl
    newName: irl
    newTag: latest
