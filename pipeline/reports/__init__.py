"""Report folders: Markdown / CSV / JSON files and figures (`report_files`), the
self-contained report.html (`report_html`), and one writer per report."""
