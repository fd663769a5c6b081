"""OpenBot-Fleet on Zenoh: the shared bus contract and the `fleet` command.

Everything every process needs lives here: key expressions, the event envelope and its
schemas, the journal, the blob store and session set-up.
"""
