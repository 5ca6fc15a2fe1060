mission: !!python/object/apply:os.getcwd []
