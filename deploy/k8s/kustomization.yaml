# kubectl apply -k deploy/k8s   (edit secret.yaml first; deploy/README.md)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: shoal
resources:
  - namespace.yaml
  - configmap.yaml
  - secret.yaml
  - api.yaml
  - worker.yaml
