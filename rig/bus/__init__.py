"""The bus stage: a run plan (pure), its execution (processes over SocketCAN), interface set-up, the VM."""
