"""The pages the backend serves (HTML, CSS and JavaScript; no build step)."""
