{{- if and (include "loom.secured" .) .Values.tls.create -}}
{{- $models := include "loom.models" . | fromYaml -}}
{{- $identities := list (include "loom.solverIdentity" .) -}}
{{- range $name, $_ := $models }}{{ $identities = append $identities $name }}{{ end -}}
{{- $missing := list -}}
{{- range $identities -}}
{{- $given := get $.Values.tls.identities . -}}
{{- if not (and $given $given.crt $given.key) }}{{ $missing = append $missing . }}{{ end -}}
{{- end -}}
{{- if or $missing (not .Values.tls.ca) -}}
{{- fail (printf "the project is secured: the chart needs tls.ca and a certificate (tls.identities.NAME.crt, .key) for %s; make them with python deploy/helm/tools/tls-values.py PROJECT -o tls.yaml and pass -f tls.yaml, or create the Secrets and set tls.create=false (deploy/helm/README.md)" (join ", " (ternary $identities $missing (empty $missing)))) -}}
{{- end -}}
{{- range $identities }}
{{- $given := get $.Values.tls.identities . }}
---
apiVersion: v1
kind: Secret
metadata:
  name: {{ include "loom.tlsSecret" (list $ .) }}
  labels:
    {{- include "loom.labels" $ | nindent 4 }}
  annotations:
    loom.dev/identity: {{ . | quote }}
type: kubernetes.io/tls
data:
  tls.crt: {{ $given.crt | b64enc }}
  tls.key: {{ $given.key | b64enc }}
  ca.crt: {{ $.Values.tls.ca | b64enc }}
{{- end }}
---
apiVersion: v1
kind: Secret
metadata:
  name: {{ include "loom.fullname" . }}-tokens
  labels:
    {{- include "loom.labels" . | nindent 4 }}
type: Opaque
data:
  tokens.json: {{ .Values.tls.tokens | default "{\"version\": 1, \"tokens\": []}" | b64enc }}
{{- end }}
