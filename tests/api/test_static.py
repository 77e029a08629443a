"""The dashboard's files as the service serves them, without a browser.

Chromium refuses a module script served with a non-JavaScript content type, and a module
whose import names something the imported module does not export fails to link; both would
leave the dashboard blank. This walks the module graph from ``index.html``'s entry point
over HTTP and checks each module's content type and each named import. (The browser test in
``test_dashboard.py`` runs the page itself, when Chromium is installed.)
"""

from __future__ import annotations

import re
from urllib.parse import urljoin

from .support import Running

JAVASCRIPT = {"text/javascript", "application/javascript"}
ENTRY = re.compile(r'<script type="module" src="([^"]+)"></script>')
# the dashboard's own style: `import { a, b } from "./x.js";`, `export function a(`
IMPORT = re.compile(r'^import \{([^}]*)\} from "(\.[^"]+)";$', re.MULTILINE)
EXPORT = re.compile(r"^export (?:async )?(?:function|const|let|class) ([\w$]+)", re.MULTILINE)


def test_every_dashboard_module_is_javascript_and_its_imports_are_exported(
    server: Running,
) -> None:
    index = server.client.get("/")
    assert index.status_code == 200
    entries = ENTRY.findall(index.text)
    assert len(entries) == 1, entries
    pending = [urljoin(str(index.url), entries[0])]
    sources: dict[str, str] = {}
    wanted: list[tuple[str, str, str]] = []  # (importer, imported module, name)
    while pending:
        url = pending.pop()
        if url in sources:
            continue
        r = server.client.get(url)
        assert r.status_code == 200, url
        assert r.headers["content-type"].split(";")[0].strip() in JAVASCRIPT, (url, r.headers)
        sources[url] = r.text
        for names, target in IMPORT.findall(r.text):
            module = urljoin(url, target)
            pending.append(module)
            wanted += [(url, module, n.strip()) for n in names.split(",") if n.strip()]
    assert len(sources) > 1  # the entry point and the modules it draws on
    exports = {url: set(EXPORT.findall(text)) for url, text in sources.items()}
    missing = [w for w in wanted if w[2] not in exports[w[1]]]
    assert missing == []


def test_the_event_stream_listens_for_every_kind_of_job_event() -> None:
    """An SSE event whose kind the page does not listen for is dropped by EventSource."""
    from pathlib import Path
    from typing import get_args

    from eif_exec.events import Event

    source = (Path(__file__).parents[2] / "api" / "static" / "js" / "sse.js").read_text()
    listed = re.search(r"const EVENT_KINDS = \[([^\]]*)\]", source)
    assert listed is not None
    kinds = set(re.findall(r'"(\w+)"', listed.group(1)))
    union = get_args(get_args(Event)[0])
    assert kinds == {cls.model_fields["kind"].default for cls in union}
