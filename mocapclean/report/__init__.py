"""QA reports of a cleaned shot: the JSON report and its schema, and plots."""
