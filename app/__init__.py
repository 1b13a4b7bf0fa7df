"""The GLADOS app: a Gradio workflow with an embedded viser viewer, over glados sessions."""
