"""The dashboard: a web page of the site, live, folded from the gateway and registry streams."""
