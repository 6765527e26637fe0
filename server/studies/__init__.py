"""Study output: JSON, Markdown tables and PNG figures of ppam_core's studies."""
