"""Publishing a scene on the web: compressed formats (:mod:`.formats`) and a static tour
page with a vendored third-party renderer (:mod:`.tour`)."""
