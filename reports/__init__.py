"""Report generator: the paper's tables (Markdown, LaTeX, CSV), plots and report.html (issue 3)."""
