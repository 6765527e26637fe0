"""The lab's processes: the `ppam` commands, the web process, the rig process, the study workers."""
