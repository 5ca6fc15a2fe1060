mission:
	name: x
