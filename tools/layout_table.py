"""Regenerate the module table at the end of docs/layout.md (file, lines, first sentence of its docstring).

    python tools/layout_table.py    # from the checkout
"""
import ast, re
from pathlib import Path
s = open('docs/layout.md').read()
order = ["", "model", "io", "compile", "verify", "solvers", "cases", "report", "cli", "bench"]
rows = []
for p in sorted(Path("hinf_opt").rglob("*.py")):
    if "_native" in p.parts:
        continue
    rel = p.relative_to("hinf_opt")
    folder = rel.parts[0] if len(rel.parts) > 1 else ""
    d = ast.get_docstring(ast.parse(p.read_text())) or ""
    first = " ".join(d.split("\n\n")[0].split())
    m = re.match(r"(.+?\.)(\s|$)", first)
    sent = m.group(1) if m else first
    sent = sent.replace("hinf_opt/io/schema/*.schema.json", "`io/schema/*.schema.json`")
    rows.append((order.index(folder), str(rel), len(p.read_text().splitlines()), sent))
table = "\n".join(f"| `{f}` | {n} | {t} |" for o, f, n, t in sorted(rows))
a = s.index("| module | lines | what it does |")
s = s[:a] + "| module | lines | what it does |\n|---|---|---|\n" + table + "\n"
open('docs/layout.md', 'w').write(s)
