"""Law variants of the ci_small link drag for the predictions (issue 10 item 5): whole-link fit, two-length side
law, v2 side only, v2 + end faces shielded / exposed."""
import json, sys
from pathlib import Path
d = Path(sys.argv[1])
summ = json.loads((d / "drag_summary.json").read_text())
v2 = json.loads((d / "drag_law_v2.json").read_text())
out = d / "variants"; out.mkdir(exist_ok=True)
def maladen(entry, name):
    return {"format": "sandswim-law/1", "kind": "maladen", "name": name, "units": "N/m",
            "provenance": f"{d.name}/drag_summary.json faces.{name}", **{k: entry[k] for k in ("C_S", "C_F", "C_L", "gamma")}}
(out / "whole_link.json").write_text(json.dumps(maladen(summ["faces"]["whole_link_law"], "whole_link_law")))
side_only = {k: v for k, v in v2.items() if k not in ("end_face", "applied")}
(out / "v2_side_only.json").write_text(json.dumps(side_only))
(out / "v2_shielded.json").write_text(json.dumps(v2))
exp = json.loads(json.dumps(v2)); exp["applied"]["inner_faces"] = "exposed"
(out / "v2_exposed.json").write_text(json.dumps(exp))
print(sorted(p.name for p in out.iterdir()))
