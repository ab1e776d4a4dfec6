"""``sb3-paramact compare``: train actor variants side by side under the project's protocol and report."""
