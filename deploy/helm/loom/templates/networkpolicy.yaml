{{- if .Values.networkPolicy.enabled -}}
{{- $fullname := include "loom.fullname" . -}}
# Only the solver reaches the models: their model port admits the solver's pods and nobody else; their
# health port admits whoever networkPolicy.healthFrom names (the kubelet's probes come from the node).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ $fullname }}-models
  labels:
    {{- include "loom.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "loom.selector" (list . "model") | nindent 6 }}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              {{- include "loom.selector" (list . "solver") | nindent 14 }}
      ports:
        - port: {{ .Values.ports.model }}
          protocol: TCP
    {{- with .Values.networkPolicy.healthFrom }}
    - from:
        {{- toYaml . | nindent 8 }}
      ports:
        - port: {{ $.Values.ports.modelHealth }}
          protocol: TCP
    {{- end }}
{{- if .Values.networkPolicy.solverFrom }}
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: {{ $fullname }}-solver
  labels:
    {{- include "loom.labels" . | nindent 4 }}
spec:
  podSelector:
    matchLabels:
      {{- include "loom.selector" (list . "solver") | nindent 6 }}
  policyTypes: [Ingress]
  ingress:
    - from:
        {{- toYaml .Values.networkPolicy.solverFrom | nindent 8 }}
      ports:
        - port: {{ .Values.ports.solver }}
          protocol: TCP
        - port: {{ .Values.ports.token }}
          protocol: TCP
    - ports:
        - port: {{ .Values.ports.solverHealth }}
          protocol: TCP
{{- end }}
{{- end }}
