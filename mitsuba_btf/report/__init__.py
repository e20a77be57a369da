"""The static HTML report: figures, measurement tables and an interactive BTF viewer.

:func:`write_report` writes ``OUT/index.html``, a page that opens from the
file system with no server and no network.  Its viewer blends the stored
images of a BTF in the browser with the Eq. 8 weights of the ``M`` stored
settings nearest (Eq. 6) to four slider angles.

All figure code lives here: :mod:`.figures` draws a pipeline run's figures
(the paper's Fig. 3, 5, 7, 8) and builds its page; :mod:`.plates` holds the
Fig. 5 and Fig. 8 plates that benchmarks also draw.
"""

from .atlas import ViewerAtlas, build_atlas, write_atlas
from .html import ImageItem, Section, Table, write_report
from .viewer_js import VIEWER_JS

__all__ = ["write_report", "Section", "ImageItem", "Table", "ViewerAtlas", "build_atlas",
           "write_atlas", "VIEWER_JS"]
