"""hil test suite: unit tests per module, protocol transcripts, end-to-end runs on fakes."""
