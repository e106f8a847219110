"""Copy docs/RUNTIME.md (from its "## Quick start" on, headings one level down) into the README's
runtime section, which ends where "## Performance" begins. Run after editing docs/RUNTIME.md.

    python scripts/sync_readme.py
"""

import re
from pathlib import Path

root = Path(__file__).resolve().parents[1]
readme, runtime = root / "README.md", (root / "docs" / "RUNTIME.md").read_text()
body = runtime[runtime.index("## Quick start"):]
body = re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M).strip() + "\n\n"
body = body.replace("](../", "](").replace("](figures/", "](docs/figures/")  # links from the root
text = readme.read_text()
start, end = text.index("### Quick start"), text.index("## Performance")
readme.write_text(text[:start] + body + text[end:])
print(f"README runtime section: {len(body.splitlines())} lines from docs/RUNTIME.md")
