"""Services: the domain logic the routes and the CLI call."""
