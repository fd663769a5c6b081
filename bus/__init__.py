"""The bus library, the bottom layer every process imports: key expressions, the event envelope and
its schemas, the codec, the journal, the blob store, sessions, the service shell and its runner."""
