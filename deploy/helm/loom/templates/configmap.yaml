{{- /*
The project file the solver reads: the given one, with every hosted model (run:) rewritten as the address of
its Service, and the paths of the author's machine (solver.state, security.dir) dropped: the journal is on the
StatefulSet's volume (--state-dir) and the certificates come from Secrets (flags).
*/ -}}
{{- $p := include "loom.project" . | fromYaml -}}
{{- $models := include "loom.models" . | fromYaml -}}
{{- $rewritten := dict -}}
{{- range $name, $m := $p.models -}}
{{- if hasKey $models $name -}}
{{- $_ := set $rewritten $name (dict "address" (include "loom.address" (list $ $name (get $models $name)))) -}}
{{- else -}}
{{- $_ := set $rewritten $name $m -}}
{{- end -}}
{{- end -}}
{{- $_ := set $p "models" $rewritten -}}
{{- if kindIs "map" $p.solver -}}
{{- $_ := unset $p.solver "state" -}}
{{- end -}}
{{- if kindIs "map" $p.security -}}
{{- $_ := unset $p.security "dir" -}}
{{- end -}}
apiVersion: v1
kind: ConfigMap
metadata:
  name: {{ include "loom.fullname" . }}-project
  labels:
    {{- include "loom.labels" . | nindent 4 }}
data:
  project.yaml: |
    # {{ $p.name }}, as the solver of release {{ .Release.Name }} reads it (rendered by the Loom chart).
    {{- toYaml $p | nindent 4 }}
