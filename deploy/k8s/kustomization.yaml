# kubectl apply -k deploy/k8s   (after loading the distribution file into the volume, see
# pvc.yaml). The image is built with deploy/Dockerfile.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/name: cmm-accuracy
    includeSelectors: false
resources:
  - pvc.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
