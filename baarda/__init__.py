"""baarda's command line (``baarda``) and Python client (``baarda.client``)."""
