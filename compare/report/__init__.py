"""Reading and presenting a store: the one reading of its runs and metrics, the
tables (one ``Grid`` model, rendered as Markdown, LaTeX, HTML or CSV), the figures,
the self-contained HTML page, and the paper's figures reproduced."""
